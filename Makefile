# Set-up and main jobs. Only python3 and make are needed on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv demo test bench calibrate assets clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

demo: venv
	$(BIN)/twin reproduce --quick --out out/quick

test: venv
	$(BIN)/python -m pytest

bench: venv
	$(BIN)/python -m benchmarks

calibrate: venv
	$(BIN)/twin calibrate

assets: venv
	$(BIN)/twin assets build

clean:
	rm -rf $(VENV) out .pytest_cache
