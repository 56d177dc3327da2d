# nightshow: `make demo` compiles the bundled show and rehearses it with the dashboard; `make test` runs the suite.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
NS     := $(VENV)/bin/nightshow
SPEED  ?= 2
# rehearsal clock speed for `make demo`; `make demo SPEED=1` on a machine whose browser renders in software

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

# The paper's show rehearsed on this machine: 16 drone processes, the dashboard on
# http://127.0.0.1:8080, take-off 30 s (simulated) after every drone is up, the clock at $(SPEED)x;
# then the report. At 2x the drone processes take about 0.7 of a 2-core machine's cores (1.3-1.6 at 4x,
# which keeps up only on an otherwise idle machine: `make demo SPEED=4`).
demo: $(VENV)/.installed
	$(NS) compile shows/singapore16.toml -o build/singapore16.nshow
	$(NS) report build/singapore16.nshow -o build/singapore16-report.html
	$(NS) rehearse build/singapore16.nshow --start-in 30s --speed $(SPEED) --report build/rehearsal.json

# One pytest worker per core; the real-time tests share one of them, and the groups go out in the order
# tests/conftest.py sorts them, longest first (--no-loadscope-reorder: xdist would sort them by test count).
# `make test JOBS=0` runs everything in one process.
JOBS ?= auto
test: $(VENV)/.installed-test $(CHROMIUM)
	$(PY) -m pytest -q -n $(JOBS) --dist loadgroup --no-loadscope-reorder

bench: $(VENV)/.installed
	$(PY) bench/compile.py

# Regenerate link/_dialect.py from link/nightshow.xml (a test checks the committed module is current).
dialect: $(VENV)/.installed
	$(PY) link/_generate.py

clean:
	rm -rf build $(VENV)
