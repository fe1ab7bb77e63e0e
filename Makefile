# evnav: `make run` flies the default mission, `make test` runs the whole suite.
# Both create .venv and install what is missing, the system library Open3D needs included.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench clean syslibs browser

$(STAMP): pyproject.toml
	@$(MAKE) --no-print-directory syslibs
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[test]'
	@touch $(STAMP)

# Open3D's wheel links against libusb-1.0; Debian ships it as libusb-1.0-0.
syslibs:
	@if ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then :; \
	elif [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
		echo "installing libusb-1.0-0 (needed by Open3D)"; \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0 >/dev/null; \
	else \
		echo "evnav: Open3D needs the system library libusb-1.0 (Debian/Ubuntu: sudo apt-get install libusb-1.0-0)" >&2; exit 1; \
	fi

# report.html's browser test drives Debian's Chromium through playwright (no browser download): installed
# with apt when run as root; otherwise, or when apt cannot get it, that test is skipped and says why.
browser:
	@if [ -x /usr/bin/chromium ]; then :; \
	elif [ "$$(id -u)" = "0" ] && command -v apt-get >/dev/null; then \
		echo "installing chromium (for the report.html browser test)"; \
		{ apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; } || \
		echo "evnav: chromium could not be installed: the report.html browser test will be skipped" >&2; \
	else \
		echo "evnav: no /usr/bin/chromium (Debian/Ubuntu: sudo apt-get install chromium): the report.html browser test will be skipped" >&2; \
	fi

run: $(STAMP)
	$(BIN)/evnav simulate

# One pytest worker per core (at most 4); a test file stays on one worker, so its module fixtures
# (a Monte-Carlo campaign, a recorded run) are computed once. `make test PYTEST_ARGS=` runs serially.
PYTEST_ARGS ?= -n auto --maxprocesses 4 --dist loadfile

test: $(STAMP) browser
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q $(PYTEST_ARGS)

lint: $(STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py

clean:
	rm -rf $(VENV) build *.egg-info src/*.egg-info
