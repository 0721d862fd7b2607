# Two entry points for a fresh machine with only Python 3.11+: `make demo` and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python

.PHONY: demo test bench clean

$(VENV)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

demo: $(VENV)/.installed
	$(VENV)/bin/flexarm demo --out dist

test: $(VENV)/.installed
	$(PY) -m pytest -q

bench: $(VENV)/.installed
	$(VENV)/bin/flexarm bench
	$(VENV)/bin/flexarm bench --stage1
	$(VENV)/bin/flexarm bench --fmu
	$(VENV)/bin/flexarm bench --batch 16

clean:
	rm -rf $(VENV) dist build *.egg-info
