# Two commands do all set-up on a fresh Debian/Ubuntu machine with Python 3.11:
#   make demo   fly the SITL mission end to end from a sentence (simulator process + companion
#               process: instruction -> goal image -> ViNT route following by camera -> PX4)
#   make test   lint + the whole test suite
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
CORE_STAMP := $(VENV)/.installed-core
OUT ?= out/demo
INSTRUCTION ?= fly where I can get my morning caffeine
# llama-cpp-python compiles from source: a native (-march=native) build crashed on these CPUs,
# a portable AVX2 build works. Built wheels are cached by pip, so this costs minutes once.
export CMAKE_ARGS ?= -DGGML_NATIVE=OFF -DGGML_AVX=ON -DGGML_AVX2=ON -DGGML_FMA=ON -DGGML_F16C=ON

.PHONY: demo test bench lint format setup clean

# The demo's set-up: everything but llama-cpp-python, which compiles from source for about 10
# minutes and serves only the llama_cpp instruction backend (the demo grounds with the shipped
# MiniLM encoder); `make test` adds it and tests it.
$(CORE_STAMP): requirements.txt setup.cfg pyproject.toml scripts/ensure_system_deps.sh
	bash scripts/ensure_system_deps.sh
	bash scripts/check_free_space.sh $(VENV) 8
	@$(PYTHON) -c 'import sys; assert sys.version_info[:2] == (3, 11), "Python 3.11 is required, found " + sys.version.split()[0] + ": run make PYTHON=/path/to/python3.11"'
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	grep -v '^llama_cpp_python==' requirements.txt > $(VENV)/requirements-core.txt
	$(PY) -m pip install -q --disable-pip-version-check -r $(VENV)/requirements-core.txt
	# MAVProxy, the tests' GCS: without its optional GUI dependencies (they pull a second,
	# non-headless OpenCV and VTK); its console needs only what requirements.txt has.
	$(PY) -m pip install -q --disable-pip-version-check --no-deps MAVProxy==1.8.75
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	touch $(CORE_STAMP)

$(STAMP): $(CORE_STAMP)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	touch $(STAMP)

setup: $(STAMP)

demo: $(CORE_STAMP)
	$(PY) -m vlfly_tools.cli demo --profile mission_profiles/px4_sitl_vlfly.yaml --out $(OUT) \
		--instruction "$(INSTRUCTION)"

test: $(STAMP)
	$(PY) scripts/check_imports.py
	$(PY) -m ruff check .
	$(PY) -m ruff format --check .
	$(PY) -m mypy
	# Both cores for everything but the real autopilots (real-time tests in one xdist group,
	# never beside each other); then the real PX4 / ArduCopter SITL tests alone, since PX4's
	# take-off was seen to stall low beside a busy core (they skip without the binaries).
	$(PY) -m pytest -n 2 --dist loadgroup -m "not real_sitl" --durations=20
	$(PY) -m pytest -m real_sitl --durations=10

bench: $(STAMP)
	$(PY) bench/run_all.py --out out/bench

lint: $(STAMP)
	$(PY) -m ruff check .

format: $(STAMP)
	$(PY) -m ruff format .
	$(PY) -m ruff check --fix .

clean:
	rm -rf $(VENV) out .pytest_cache .ruff_cache *.egg-info
