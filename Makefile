# sard — the two commands of the README's quick start are `make demo` and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
SHARED ?= ../shared
STORE := $(or $(STATE_DIRECTORY),$(or $(XDG_DATA_HOME),$(HOME)/.local/share)/sard)/models
DEFAULT_MODEL := yolox_nano_coco_dyn.onnx
# The model for the demo and tests: $SARD_MODEL, else ../shared/models, else the model store.
SARD_MODEL ?= $(firstword $(wildcard $(SHARED)/models/$(DEFAULT_MODEL) $(STORE)/$(DEFAULT_MODEL)))
export SARD_MODEL

.PHONY: venv test demo lint reliability clean model-check

$(BIN)/.installed: pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $@

venv: $(BIN)/.installed

model-check:
	@test -n "$(SARD_MODEL)" && test -f "$(SARD_MODEL)" || { \
	  echo "sard: no detector model: download $(DEFAULT_MODEL) (YOLOX-nano COCO, Apache-2.0; see docs/detection.md) and put it in $(STORE)/ or set SARD_MODEL=/path/to/model.onnx" >&2; \
	  exit 2; }

test: venv model-check
	$(BIN)/pytest

demo: venv
	$(BIN)/sard demo

lint: venv
	$(BIN)/ruff check sard tests sitl benchmarks
	$(BIN)/ruff format --check sard tests sitl benchmarks
	$(BIN)/mypy --strict sard tests sitl benchmarks

# The long reliability runs (docs/reliability.md): ~1 h 45 min in all. Fast cases: pytest -m fault.
reliability: venv model-check
	nice -n 10 $(BIN)/python benchmarks/soak.py --minutes 30
	nice -n 10 $(BIN)/python benchmarks/crashloop.py --kills 100
	nice -n 10 $(BIN)/python benchmarks/packet_loss.py --minutes 10 --loss 0.05 0.20
	nice -n 10 $(BIN)/python benchmarks/webhook_down.py --minutes 10
	nice -n 10 $(BIN)/python benchmarks/fuzz_mavlink.py --frames 1000000

clean:
	rm -rf $(VENV) .mypy_cache .ruff_cache .pytest_cache
