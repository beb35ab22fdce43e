# Fresh machine: only Python 3.11 and the package registries are needed.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
EXTRAS := dev,bench,data,plot,ros2,sim

.PHONY: demo test bench install warm browser clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[$(EXTRAS)]'
	$(BIN)/pft warm
	touch $(STAMP)

install: $(STAMP)

# numba's kernels compiled into its on-disk cache, so that no service compiles at its first start
warm: $(STAMP)
	$(BIN)/pft warm

# The viewer's screenshot test renders in headless Chromium (Debian package); install it
# where apt is available and we are root. Elsewhere that one test says why it skips.
browser:
	@if command -v chromium >/dev/null 2>&1; then :; \
	elif command -v apt-get >/dev/null 2>&1 && [ "$$(id -u)" = 0 ]; then \
		echo "installing chromium for the viewer's screenshot test"; \
		(apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null) \
			|| echo "warning: could not install chromium; the screenshot test will skip"; \
	else echo "note: chromium not installed and apt unavailable; the screenshot test will skip"; fi

demo: $(STAMP)
	$(BIN)/pft demo

test: $(STAMP) browser
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/pft bench all

clean:
	rm -rf $(VENV) pft-data .pytest_cache
