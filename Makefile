# The two entry points of a fresh machine: `make demo` and `make test`.
# Both create .venv when missing and install the CPU torch pin with the package in one pip call
# (constraints.txt), so nothing pulls a CUDA build of torch.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.touchgrasp-installed
OUT    ?= demo_out
PYTEST_ARGS ?=

.PHONY: demo test install sysdeps clean

$(PY):
	$(PYTHON) -m venv $(VENV)

sysdeps:
	@bash .ci/sysdeps.sh

$(STAMP): pyproject.toml constraints.txt | $(PY)
	@bash .ci/sysdeps.sh
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -c constraints.txt torch==2.13.0 -e ".[all,dev]"
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/touchgrasp demo --out $(OUT) --force

test: $(STAMP)
	$(PY) -m pytest -n 2 --dist loadfile $(PYTEST_ARGS)

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
