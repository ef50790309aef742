# sard — the two commands of the README's quick start are `make demo` and `make test`.
# Both run on what the checkout carries: the project's own models (models/), its test data
# (tests/data/). `$SARD_MODEL`, when a user sets it, points the demo and the live tests at
# another model; ../shared, when it is beside the checkout, adds evaluations on external data.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
MAVPROXY := .venv-mavproxy/bin/mavproxy.py

.PHONY: venv test demo lint reliability clean

$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $@

venv: $(BIN)/.installed

# MAVProxy, a real ground station for the GCS end-to-end test, in its own venv: its GUI
# dependencies clash with opencv-python-headless, so only what its headless core needs.
$(MAVPROXY):
	$(PY) -m venv .venv-mavproxy
	.venv-mavproxy/bin/pip install -q --no-deps mavproxy pymavlink pyserial numpy defusedxml pynmeagps

test: venv $(MAVPROXY)
	$(BIN)/pytest

demo: venv
	$(BIN)/sard demo

lint: venv
	$(BIN)/ruff check sard tests sitl benchmarks
	$(BIN)/ruff format --check sard tests sitl benchmarks
	$(BIN)/mypy --strict sard tests sitl benchmarks
	$(BIN)/lint-imports
	$(BIN)/vulture sard sitl benchmarks tests vulture_whitelist.py --min-confidence 60

# The long reliability runs (docs/reliability.md): ~1 h 45 min in all. Fast cases: pytest -m fault.
reliability: venv
	nice -n 10 $(BIN)/python benchmarks/soak.py --minutes 30
	nice -n 10 $(BIN)/python benchmarks/crashloop.py --kills 100
	nice -n 10 $(BIN)/python benchmarks/packet_loss.py --minutes 10 --loss 0.05 0.20
	nice -n 10 $(BIN)/python benchmarks/webhook_down.py --minutes 10
	nice -n 10 $(BIN)/python benchmarks/fuzz_mavlink.py --frames 1000000

clean:
	rm -rf $(VENV) .venv-mavproxy .mypy_cache .ruff_cache .pytest_cache
