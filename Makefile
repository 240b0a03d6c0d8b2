# `make test` and `make demo` set up .venv on first use (CPU torch pinned: an unpinned torch pulls CUDA).
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
# test files run in this many pytest-xdist workers, one torch thread each (tests/conftest.py); 2 on a 2-core machine
TEST_WORKERS ?= 2

.PHONY: test demo lint bench clean

$(STAMP): pyproject.toml
	test -x $(PY) || python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q torch==2.13.0
	$(PY) -m pip install -q -e '.[dev]'
	touch $(STAMP)

test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

demo: $(STAMP)
	$(VENV)/bin/rulealign run recipes/tiny-cpu
	$(PY) eval/verify_report.py --eval_dir runs/tiny-cpu/eval --report runs/tiny-cpu/report \
	  --reprompt_dir runs/tiny-cpu/reprompt

lint: $(STAMP)
	$(VENV)/bin/ruff check rulealign recipes eval tests benchmarks examples

bench: $(STAMP)
	$(PY) -m benchmarks.bench

clean:
	rm -rf runs
