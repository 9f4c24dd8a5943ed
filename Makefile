# pyranav: top-level entry points. `make hil` is the main job, `make test` runs every test.
# Every target that needs tools depends on `setup`, so each works as the first command on a fresh machine.

SHELL     := /bin/bash
PYTHON    ?= python3
VENV      := .venv
PY        := $(VENV)/bin/python
PYRANAV   := $(VENV)/bin/pyranav
APT_PKGS  := gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm libcmocka-dev clang libclang-rt-14-dev \
             valgrind pkg-config make gcc chromium
JOBS      ?= 2
# pytest-xdist workers of make test (0 = one process); parallel jobs of its C stage (firmware builds and suites)
TEST_JOBS ?= 2
FW_JOBS   ?= 2
REPORT    ?= reports/nightly

.PHONY: setup apt venv build test test-c test-py hil fuzz flash clean help
.DEFAULT_GOAL := help

help:
	@echo "make hil    - nightly HIL suite on emulated boards, report in $(REPORT)/"
	@echo "make test   - every test: C (cmocka, plain + sanitized, on-target in QEMU), Python, quick HIL suite"
	@echo "              (C in FW_JOBS=$(FW_JOBS) make jobs, Python in TEST_JOBS=$(TEST_JOBS) pytest-xdist workers)"
	@echo "make setup  - install apt packages and the .venv (idempotent; run by test and hil)"
	@echo "make build  - firmware: host core, twin, ARM images, into build/"
	@echo "make fuzz   - long libFuzzer runs over the frame parser and command handler"
	@echo "make flash  - flash the disco image to an STM32F4-Discovery (openocd)"

setup: apt venv

# apt: install only what is missing, so a prepared machine skips it in a second.
apt:
	@missing=""; for p in $(APT_PKGS); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "setup: installing apt packages:$$missing"; \
	  SUDO=""; [ "$$(id -u)" = 0 ] || SUDO=sudo; \
	  $$SUDO apt-get update -q && \
	  DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -q --no-install-recommends $$missing; \
	else echo "setup: apt packages present"; fi

venv: $(VENV)/.stamp

$(VENV)/.stamp: pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@

build: setup
	$(MAKE) -C firmware all

test-c: setup
	$(MAKE) -C firmware -j$(FW_JOBS) --output-sync=target test

test-py: setup
	$(PY) -m pytest -q -n $(TEST_JOBS)

test: setup
	$(MAKE) -C firmware -j$(FW_JOBS) --output-sync=target test
	$(PY) -m pytest -n $(TEST_JOBS)
	@echo "make test: all C and Python tests passed"

hil: setup
	$(MAKE) -C firmware all
	$(PYRANAV) hil run nightly --jobs $(JOBS) --report $(REPORT)

fuzz: setup
	$(MAKE) -C firmware fuzz-long

flash: setup
	$(MAKE) -C firmware flash

clean:
	rm -rf build reports
