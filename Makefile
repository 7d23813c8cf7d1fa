# Reality Fusion — `make setup`, then `make run` or `make test`.
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
CONFIG ?= configs/sim_maze.yaml
# Root installs Debian packages directly; anyone else goes through sudo.
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)

.PHONY: setup system-packages node-version stale-folders run test bench mutate clean

setup: system-packages stale-folders
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	npm ci --no-audit --no-fund --silent
	@# The install's build step (setup.py) bundles the XR page with esbuild into web/xr/dist/.
	$(PY) -m pip install --quiet -c constraints.txt -e '.[test]'

# Debian's Chromium drives the browser tests (Playwright never downloads a browser here).
system-packages:
	@if [ ! -x /usr/bin/chromium ]; then \
		$(SUDO) apt-get update -qq && \
		DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq chromium fonts-dejavu-core; \
	fi
	@# Node and npm install and bundle the WebXR page's JavaScript (web/xr/, package-lock.json).
	@if ! command -v npm >/dev/null; then \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq nodejs npm; \
	fi
	@$(MAKE) --no-print-directory node-version
	@# tc and unshare shape a private loopback for the remote-link test (tests/test_remote_link.py).
	@if ! command -v tc >/dev/null || ! command -v unshare >/dev/null; then \
		$(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq iproute2 util-linux; \
	fi

# esbuild needs Node.js >= 18; Ubuntu 22.04's apt nodejs is 12 (README, "Node for the XR page").
node-version:
	@node -e 'process.exit(Number(process.versions.node.split(".")[0]) >= 18 ? 0 : 1)' || { \
		echo "make setup: Node.js $$(node --version) is too old for esbuild (needs >= 18): see README, 'Node for the XR page'" >&2; exit 1; }

# web/ and configs/ were server/web/ and rf/configs/. A folder left there holding only ignored files
# (an old bundle, __pycache__) would be imported as a namespace package in their place: remove it.
stale-folders:
	@rm -rf server/web/xr/dist  # the old bundle's place
	@for d in server/web rf/configs; do \
		if [ -d $$d ] && [ -e .git ] && [ -z "$$(git ls-files --cached --others --exclude-standard -- $$d)" ]; then \
			echo "removing $$d/ (only ignored files; it moved to the top level)"; rm -rf $$d; \
		fi; \
	done

# `make run PORT=8001` when 8000 is taken.
run:
	$(VENV)/bin/rf serve --config $(CONFIG) $(if $(PORT),--port $(PORT))

test:
	$(PY) -m pytest -q

bench:
	$(PY) -m pip install --quiet -c constraints.txt -e '.[test,bench]'
	@for script in bench/bench_*.py; do echo "== $$script"; $(PY) $$script || exit 1; done

# Mutation testing of the safety core (not in CI: the eleven groups take about 25 minutes on 2 idle cores; --groups runs some); writes bench/results/mutation.json.
mutate:
	$(PY) -m pip install --quiet -e '.[test,mutate]'
	$(PY) bench/mutation.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info node_modules web/xr/dist
