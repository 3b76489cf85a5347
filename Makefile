PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast style lint bench install clean screenshots lock

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/gaitlab demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m "not slow"

# style: ruff's checks and formatting; lint: style and mypy (run by .ci/run before the tests)
style: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

lint: style
	$(BIN)/mypy gaitlab service

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

# docs/images/: each recording's first-open view in the native Rerun viewer (needs Xvfb + a Vulkan driver, e.g.
# Debian xvfb mesa-vulkan-drivers, when there is no display; CPU heavy, a few minutes; CI does not run it)
screenshots: $(STAMP)
	$(BIN)/python tools/screenshots.py docs/images

# constraints.txt: the exact versions the Docker image installs (pip install -c constraints.txt), from a fresh
# venv of the service's dependencies; run it on Python 3.11 (the image's) and commit the result.
LOCK_PYTHON ?= python3.11
lock:
	@tmp=$$(mktemp -d) && trap 'rm -rf "$$tmp"' EXIT \
	&& $(LOCK_PYTHON) -m venv "$$tmp/venv" \
	&& "$$tmp/venv/bin/python" -m pip install --quiet --no-cache-dir '.[service]' \
	&& { echo "# pip freeze of a fresh venv with gaitlab[service] ($$("$$tmp/venv/bin/python" -V), $$(uname -m)), made by"; \
	     echo "# 'make lock' on $$(date -u +%Y-%m-%d). The Dockerfile installs with pip install -c constraints.txt."; \
	     "$$tmp/venv/bin/python" -m pip freeze --exclude gaitlab; } > constraints.txt.new \
	&& mv constraints.txt.new constraints.txt && echo "constraints.txt: $$(grep -vc '^#' constraints.txt) packages"

clean:
	rm -rf $(VENV) build *.egg-info
