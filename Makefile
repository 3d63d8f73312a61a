# Every target sets itself up on a fresh machine: a venv, the Debian packages the
# parts need (when running as root), torch's CPU wheel first, then the project.
PY      := .venv/bin/python
PIP     := .venv/bin/pip
STAMP   := .venv/.installed
APT_PKGS := libusb-1.0-0 chromium
# Where torch comes from: pip's own index by default (this project's machines serve the CPU
# wheel there); on plain PyPI under Linux give https://download.pytorch.org/whl/cpu.
TORCH_INDEX ?=

.PHONY: setup test test-quick studio bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml
	@if [ "$$(id -u)" = "0" ]; then \
	  missing=""; for p in $(APT_PKGS); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	  if [ -n "$$missing" ]; then echo "apt-get install$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing; fi; \
	fi
	@[ -x $(PY) ] || python3 -m venv .venv
	# torch first: an open range would pick a 5.5 GB CUDA build in a fresh venv.
	$(PIP) install -q torch==2.13.0 $(if $(TORCH_INDEX),--index-url $(TORCH_INDEX))
	$(PIP) install -q -e '.[dev]'
	@touch $(STAMP)

# The whole suite (what CI runs): budget 10 minutes on 2 quiet cores; measured 15.5 min
# (499 tests, 2026-12-17, a quiet 2-core AMD EPYC), so it is over budget. test-quick leaves
# out the tests marked slow (closed-loop rates, Chromium, physics acceptance checks).
test: setup
	$(PY) -m pytest tests

test-quick: setup
	$(PY) -m pytest tests -m "not slow"

studio: setup
	.venv/bin/lan-o3dp studio

bench: setup
	$(PY) -m pytest tests/bench -s -q

clean:
	rm -rf .venv build *.egg-info
