"""A fake Temperature Control Lab on a pseudo-terminal: the board's firmware text protocol backed by
`tclab.TCLabModel` physics, so `rulealign control --plant tclab` can be tried and tested without hardware.

    python -m rulealign.plants.fake_tclab --speedup 60      # prints the port, serves until Ctrl-C
    rulealign control --plant tclab --port /dev/pts/N --sample_time 0.1 ...

Commands (case-insensitive, one per line, as TCLab-sketch): A, LED x, P1 x, P2 x, Q1 x, Q2 x, R1, R2, SCAN, T1, T2,
VER, X. Lab time runs `speedup` times faster than wall time. Every command is kept in `commands`; `stopped` says
an `X` came; like the firmware, an unknown command switches the heaters off. POSIX only (os.openpty).
"""

from __future__ import annotations

import contextlib
import io
import os
import threading
import time
import tty

VERSION = "TCLab Firmware 2.0.1 (rulealign fake board)"


class FakeBoard:
    def __init__(self, speedup: float = 1.0, ambient: float = 21.0) -> None:
        from tclab import TCLabModel

        if not speedup > 0:
            raise ValueError(f"speedup={speedup!r}; allowed: a number > 0")
        with contextlib.redirect_stdout(io.StringIO()):
            self.model = TCLabModel(synced=False)
        self.model.Ta = self.model._T1 = self.model._T2 = self.model._H1 = self.model._H2 = float(ambient)
        self.model.tlast = 0.0
        self.speedup = float(speedup)
        self.master, self._slave = os.openpty()
        tty.setraw(self._slave)  # no echo, no line editing: bytes pass as the USB serial port passes them
        self.port = os.ttyname(self._slave)
        self.commands: list[str] = []
        self.stopped = False
        self._t0 = time.monotonic()
        self._lock = threading.Lock()
        self._closing = False
        self.frozen = False  # True: reads commands and answers none (a hung firmware), as a fault to test against
        self._thread = threading.Thread(target=self._serve, name="fake-tclab", daemon=True)
        self._thread.start()

    # -- physics -------------------------------------------------------------------------------
    def lab_time(self) -> float:
        return (time.monotonic() - self._t0) * self.speedup

    @property
    def Q1(self) -> float:
        return float(self.model._Q1)

    @property
    def Q2(self) -> float:
        return float(self.model._Q2)

    def _answer(self, line: str) -> str:
        m = self.model
        m.update(self.lab_time())
        parts = line.strip().split()
        cmd = parts[0].upper() if parts else ""
        arg = float(parts[1]) if len(parts) > 1 else None
        clip = lambda v, hi=100.0: max(0.0, min(hi, v))  # noqa: E731
        if cmd == "A":
            m._Q1 = m._Q2 = 0
            self.stopped = False
            return "Start"
        if cmd == "LED" and arg is not None:
            return f"{clip(arg)}"
        if cmd in ("P1", "P2") and arg is not None:
            setattr(m, f"_{cmd}", clip(arg, 255.0))
            return f"{getattr(m, f'_{cmd}')}"
        if cmd in ("Q1", "Q2") and arg is not None:
            setattr(m, f"_{cmd}", clip(arg))
            return f"{getattr(m, f'_{cmd}')}"
        if cmd == "R1":
            return f"{m._Q1}"
        if cmd == "R2":
            return f"{m._Q2}"
        if cmd == "T1":
            return f"{m.measurement(m._T1):.2f}"
        if cmd == "T2":
            return f"{m.measurement(m._T2):.2f}"
        if cmd == "SCAN":
            return "\r\n".join([f"{m.measurement(m._T1):.2f}", f"{m.measurement(m._T2):.2f}", f"{m._Q1}", f"{m._Q2}"])
        if cmd == "VER":
            return VERSION
        if cmd == "X":
            m._Q1 = m._Q2 = 0
            self.stopped = True
            return "Stop"
        m._Q1 = m._Q2 = 0  # the firmware's answer to an unknown command: sleep, heaters off
        return "Stop"

    # -- serial --------------------------------------------------------------------------------
    def _serve(self) -> None:
        buf = b""
        while not self._closing:
            try:
                chunk = os.read(self.master, 1024)
            except OSError:  # the pty went away
                return
            if not chunk:
                return
            buf += chunk
            while b"\n" in buf:
                raw, buf = buf.split(b"\n", 1)
                line = raw.decode("ascii", "replace").strip()
                if not line or self.frozen:
                    continue
                with self._lock:
                    self.commands.append(line)
                    reply = self._answer(line)
                try:
                    os.write(self.master, (reply + "\r\n").encode())
                except OSError:
                    return

    def close(self) -> None:
        self._closing = True
        for fd in (self._slave, self.master):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> FakeBoard:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def main(argv: list[str] | None = None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m rulealign.plants.fake_tclab", description=__doc__.splitlines()[0])
    ap.add_argument("--speedup", type=float, default=1.0, help="lab seconds per wall second")
    ap.add_argument("--ambient", type=float, default=21.0, help="ambient temperature (degC)")
    args = ap.parse_args(argv)
    board = FakeBoard(args.speedup, args.ambient)
    print(f"fake TCLab on {board.port} (speedup {args.speedup:g}); Ctrl-C stops it", flush=True)
    try:
        while True:
            time.sleep(1.0)
    except KeyboardInterrupt:
        pass
    finally:
        board.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
