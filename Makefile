# Set-up and main jobs. Only python3 and make are needed on a fresh machine.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: venv browser demo test bench calibrate assets mutate clean

venv: $(STAMP)

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

# Debian's Chromium for the browser test of the Rerun view (tests/test_view_browser.py); needs root (CI is)
CHROMIUM := /usr/lib/chromium/chromium
browser:
	test -x $(CHROMIUM) || { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; }

demo: venv
	$(BIN)/twin reproduce --quick --out out/quick

# one pytest worker per core (the suite is CPU-bound, each test single-process apart from the pool tests)
test: venv
	$(BIN)/python -m pytest -n auto --dist worksteal

bench: venv
	$(BIN)/python -m benchmarks

calibrate: venv
	$(BIN)/twin calibrate

assets: venv
	$(BIN)/twin assets build

# mutation testing of controllers/, twin/hardware/, twin/plant/ and the loop's metrics ([tool.mutmut] in
# pyproject.toml); about 25 minutes on 2 cores; `$(BIN)/mutmut results` lists the survivors afterwards
mutate: venv
	$(BIN)/python -m pip install --quiet -e '.[test,mutate]'
	rm -rf mutants
	$(BIN)/mutmut run --max-children 2

clean:
	rm -rf $(VENV) out .pytest_cache mutants
