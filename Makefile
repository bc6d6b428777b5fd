# modbench: every target makes and uses a local virtual environment (.venv).
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-long lint format bench clean
DEMO_OUT := sessions/demo-$(shell date +%Y%m%d-%H%M%S).mcap
NODE_TOOLS := tools/mcap-check/node_modules/.installed

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[dev]'
	touch $(STAMP)

# the independent MCAP checker (TypeScript implementation, from npm); the tests
# that use it skip when npm is not on the machine
$(NODE_TOOLS): tools/mcap-check/package-lock.json
	@if command -v npm >/dev/null 2>&1; then \
		npm ci --prefix tools/mcap-check --no-audit --no-fund --loglevel=error && touch $@; \
	else echo "npm not found: the independent MCAP check will be skipped"; fi

demo: $(STAMP)
	@mkdir -p sessions
	$(BIN)/bench run --sim --duration 10m --out $(DEMO_OUT) --calibration $(DEMO_OUT:.mcap=.toml)
	$(BIN)/bench info $(DEMO_OUT)
	@echo "next: open the report   xdg-open $(DEMO_OUT:.mcap=.html)"
	@echo "      a Kalibr imu.yaml $(BIN)/bench export $(DEMO_OUT:.mcap=.toml) --format kalibr --out demo-imu.yaml"

# loadgroup: a module whose tests share a seeded simulation runs on one worker, the
# modules with slow tests first (tests/conftest.py orders and groups them)
test: $(STAMP) $(NODE_TOOLS)
	$(BIN)/pytest -q -n 2 --dist loadgroup --no-loadscope-reorder -m "not long"

# the long fuzz runs (1,000 configs, 500 damaged recordings): minutes, not in make test
test-long: $(STAMP) $(NODE_TOOLS)
	$(BIN)/pytest -q -n 2 --dist worksteal -m long

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/pip install --quiet -e '.[dev,bench]'
	$(BIN)/python -m perf

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache tools/mcap-check/node_modules
