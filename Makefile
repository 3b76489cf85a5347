PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test test-fast lint bench install clean screenshots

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

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/mypy gaitlab service

bench: $(STAMP)
	$(BIN)/python -m benchmarks.run

# docs/images/: each recording's first-open view in the native Rerun viewer (needs Xvfb + a Vulkan driver, e.g.
# Debian xvfb mesa-vulkan-drivers, when there is no display; CPU heavy, a few minutes; CI does not run it)
screenshots: $(STAMP)
	$(BIN)/python tools/screenshots.py docs/images

clean:
	rm -rf $(VENV) build *.egg-info
