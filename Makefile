# `make demo` and `make test` do all set-up themselves on a fresh Debian machine:
# apt packages (libapriltag3 and its headers, poppler for the PDF round trip, ffmpeg to serve
# test streams),
# a .venv, and an editable install with every extra.

SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
APT_PACKAGES := libapriltag3 libapriltag-dev poppler-utils gcc ffmpeg
PYTHON ?= python3

.PHONY: install demo test test-fast lint bench clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  $(SUDO) apt-get install -y $$missing || { $(SUDO) apt-get update && $(SUDO) apt-get install -y $$missing; }; \
	fi
	@[ -x $(PY) ] || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --upgrade --quiet pip
	$(PY) -m pip install --quiet -e ".[all,dev,bench]"
	@touch $(STAMP)

demo: install
	$(VENV)/bin/nestedtag demo --out out

# -n auto: one pytest worker per core (pytest-xdist); every test makes its own files and ports
test: install
	$(PY) -m pytest -q -n auto

test-fast: install
	$(PY) -m pytest -q -n auto -m "not slow"

lint: install
	$(VENV)/bin/ruff check nestedtag datasets training calib tools tests

bench: install
	$(VENV)/bin/nestedtag bench

clean:
	rm -rf out build *.egg-info .pytest_cache
