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
	$(PIP) install -q -e '.[dev,scale]'
	@touch $(STAMP)

# The whole suite, what CI runs: one pytest worker per core (pytest-xdist, a file per worker at a
# time), one torch thread each (tests/conftest.py). Budget: 10 minutes on 2 quiet cores.
# test-quick leaves out the tests marked slow (closed-loop rates, Chromium, physics checks).
WORKERS ?= auto
test: setup
	$(PY) -m pytest tests -n $(WORKERS) --dist loadfile

test-quick: setup
	$(PY) -m pytest tests -n $(WORKERS) --dist loadfile -m "not slow"

studio: setup
	.venv/bin/lan-o3dp studio

bench: setup
	$(PY) -m pytest tests/bench -s -q

# Outside `make test` (minutes each): schemathesis against a started studio, as a viewer and as
# the controller (tools/fuzz_api.py); 10 viewers, a controller and flooders for 3 minutes,
# /api/health latency and RSS growth (tools/load_studio.py -> docs/results/load_studio.json).
.PHONY: fuzz load
FUZZ_EXAMPLES ?= 20
LOAD_SECONDS ?= 180
fuzz: setup
	$(PIP) install -q -e '.[fuzz]'
	$(PY) tools/fuzz_api.py --max-examples $(FUZZ_EXAMPLES)

load: setup
	$(PY) tools/load_studio.py --seconds $(LOAD_SECONDS) --json docs/results/load_studio.json

clean:
	rm -rf .venv build *.egg-info
