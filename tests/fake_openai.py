"""A real HTTP server on 127.0.0.1 speaking the OpenAI chat-completions protocol, with canned answers.

It answers trace requests with the rule-correct action for the state in the prompt (wrong on every
`wrong_every`-th distinct state, to exercise the rejection filter), and hint requests with a hint.
It logs the body of every request it answered; with `kill_after=k` it SIGKILLs the client process
(`client_pid`) when request k+1 arrives and answers nothing more.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import signal
import sys
import threading
import time
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

sys.path.insert(0, os.path.dirname(__file__))
from reference import reference_rule  # noqa: E402

NUM = r"(-?\d+\.\d)"
STATE_RE = re.compile(rf"T = {NUM} degC; previous action = ([^.\s]+)\..*T_low = {NUM}, T_high = {NUM}, "
                      rf"T_safe_low = {NUM}, T_safe_high = {NUM}", re.S)


def action_text(a, unit):
    return "0" if a == 0 else ("+" if a > 0 else "-") + ("2" if abs(a) == 2 else "") + unit


def parse_prev(s, unit):
    if s == "0":
        return 0
    mag = 2 if s[1:].startswith("2") else 1
    return mag if s[0] == "+" else -mag


FAIL_MODES = ("429", "500", "401", "bad_json", "html", "empty_choices", "null_content", "drop", "stall")


class State:
    """`fail`: one of FAIL_MODES, answered to every request while set (None: healthy)."""

    def __init__(self, log_path, wrong_every=5, kill_after=None, client_pid=None, delay=0.01, fail=None):
        self.log_path, self.wrong_every, self.kill_after = log_path, wrong_every, kill_after
        self.client_pid, self.delay, self.fail = client_pid, delay, fail
        self.requests = 0
        self.answered = 0
        self.killed = False
        self.lock = threading.Lock()


def make_handler(st: State):
    class H(BaseHTTPRequestHandler):
        def log_message(self, *a):
            pass

        def do_POST(self):
            body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
            req = json.loads(body)
            with st.lock:
                st.requests += 1
            if st.fail is not None and self._fail(st.fail, req):
                return
            with st.lock:
                if st.killed:
                    return  # never answer once the client was killed
                if st.kill_after is not None and st.answered >= st.kill_after:
                    st.killed = True
                    time.sleep(0.5)  # let the client persist what it already got
                    pid = st.client_pid() if callable(st.client_pid) else st.client_pid
                    if pid:
                        os.kill(pid, signal.SIGKILL)
                    return
            time.sleep(st.delay)
            text = "\n".join(m["content"] for m in req["messages"])
            unit = re.search(r"answer -2(\w+)", text)
            unit = unit.group(1) if unit else "Q"
            if "Logic Auditor" in text:
                content, reasoning = "Wait... re-check T against the band edges.", ""
            else:
                m = STATE_RE.search(text)
                T, prev, lo, hi, slo, shi = m.groups()
                a, rule = reference_rule(float(T), float(lo), float(hi), float(slo), float(shi),
                                         parse_prev(prev, unit))
                h = int(hashlib.sha256(text.encode()).hexdigest(), 16)
                if st.wrong_every and h % st.wrong_every == 0:
                    a = -a if a != 0 else 1
                reasoning = f"The rule {rule} applies."
                content = f"<answer>{action_text(a, unit)}</answer>"
                if "write one line only: T=" in text:  # the brief trace format was asked for
                    reasoning = "Let me think about every rule at length. " * 40
                    content = f"<think>\nT={T}: ... -> {rule}\n</think>\n{content}"
            resp = {"id": "x", "object": "chat.completion", "created": 0, "model": req["model"],
                    "choices": [{"index": 0, "finish_reason": "stop",
                                 "message": {"role": "assistant", "content": content,
                                             "reasoning_content": reasoning}}],
                    "usage": {"prompt_tokens": 1, "completion_tokens": 1, "total_tokens": 2}}
            out = json.dumps(resp).encode()
            with st.lock:
                if st.killed:
                    return  # the client is being killed: this answer is never delivered
            self.send_response(200)
            self.send_header("Content-Type", "application/json")
            self.send_header("Content-Length", str(len(out)))
            self.end_headers()
            self.wfile.write(out)
            with st.lock:
                st.answered += 1
                with open(st.log_path, "a") as f:
                    f.write(hashlib.sha256(json.dumps(req, sort_keys=True).encode()).hexdigest() + "\n")

        def _send(self, code, body, ctype="application/json"):
            self.send_response(code)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.end_headers()
            self.wfile.write(body)

        def _fail(self, mode, req):
            if mode == "stall":  # answer nothing for longer than the client waits
                time.sleep(2.5)
                return True
            if mode == "drop":  # close the connection without an answer
                self.close_connection = True
                return True
            if mode in ("429", "500", "401"):
                self._send(int(mode), json.dumps({"error": {"message": "no", "type": "x"}}).encode())
            elif mode == "bad_json":
                self._send(200, b'{"choices": [')
            elif mode == "html":
                self._send(200, b"<html><body>502 Bad Gateway</body></html>", "text/html")
            else:
                choices = [] if mode == "empty_choices" else [
                    {"index": 0, "finish_reason": "stop", "message": {"role": "assistant", "content": None}}]
                self._send(200, json.dumps({"id": "x", "object": "chat.completion", "created": 0,
                                            "model": req["model"], "choices": choices}).encode())
            return True

    return H


def serve(st: State):
    srv = ThreadingHTTPServer(("127.0.0.1", 0), make_handler(st))
    threading.Thread(target=srv.serve_forever, daemon=True).start()
    return srv, f"http://127.0.0.1:{srv.server_address[1]}/v1"
