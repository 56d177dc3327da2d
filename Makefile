# nightshow: `make demo` compiles, inspects and reports on the bundled show; `make test` runs the suite.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
NS     := $(VENV)/bin/nightshow

.PHONY: demo test bench clean dialect

$(VENV)/.installed: pyproject.toml
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -e .
	touch $@

$(VENV)/.installed-test: $(VENV)/.installed
	$(PY) -m pip install -q --disable-pip-version-check -e '.[test]'
	touch $@

# Browser tests drive the system Chromium (never a downloaded one).
CHROMIUM := /usr/bin/chromium
$(CHROMIUM):
	apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium

demo: $(VENV)/.installed
	$(NS) compile shows/singapore16.toml -o build/singapore16.nshow
	$(NS) inspect build/singapore16.nshow
	$(NS) report build/singapore16.nshow -o build/singapore16-report.html

test: $(VENV)/.installed-test $(CHROMIUM)
	$(PY) -m pytest -q

bench: $(VENV)/.installed
	$(PY) bench/compile.py

# Regenerate link/_dialect.py from link/nightshow.xml (a test checks the committed module is current).
dialect: $(VENV)/.installed
	$(PY) link/_generate.py

clean:
	rm -rf build $(VENV)
