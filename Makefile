# Two set-up commands: `make demo` (the main job) and `make test`.
# Both create or reuse .venv with pinned versions.
PYTHON ?= python3.11
VENV := .venv
VENV5 := .venv-bpy5
PINS := bpy==4.5.17 torch==2.15.0 pyserial==3.5 pytest==9.2.0 ruff==0.17.7
PINS5 := bpy==5.0.1 torch==2.15.0 pyserial==3.5 pytest==9.2.0
OS_LIBS := libx11-6 libxrender1 libxfixes3 libxi6 libxkbcommon0 libsm6 libice6 libgl1 libegl1
DUALPOSE := $(VENV)/bin/dualpose

.PHONY: demo test test-fast lint test5 venv oslibs bench table clean

demo: $(DUALPOSE)
	$(DUALPOSE) demo --out out/demo

test: $(DUALPOSE) lint
	$(VENV)/bin/python -m pytest -q
	$(MAKE) test5

# Everything but the tests marked slow (demo, DDP, training, Rigify, replay, ptys): under 3 minutes.
test-fast: $(DUALPOSE) lint
	$(VENV)/bin/python -m pytest -q -m "not slow"

lint: $(DUALPOSE)
	$(VENV)/bin/ruff check .

# Blender 5.0 too: every test but the slow ones (wall-clock runs, training), and the slow bakes.
test5: $(VENV5)/.stamp
	$(VENV5)/bin/python -m pytest -q -m "not slow"
	$(VENV5)/bin/python -m pytest -q -m slow tests/test_bake.py

bench: $(DUALPOSE)
	$(DUALPOSE) bench all

venv: $(DUALPOSE)

oslibs:
	@if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  missing=$$(for p in $(OS_LIBS); do dpkg -s $$p >/dev/null 2>&1 || echo $$p; done); \
	  if [ -n "$$missing" ]; then apt-get update -qq && apt-get install -y -qq $$missing; fi; \
	fi

$(DUALPOSE): Makefile | oslibs
	@command -v uv >/dev/null || $(PYTHON) -m pip install -q uv
	test -x $(VENV)/bin/python || uv venv -q --python $(PYTHON) $(VENV)
	VIRTUAL_ENV=$(VENV) uv pip install -q $(PINS)
	sh .ci/link-checkout $(VENV)
	touch $(DUALPOSE)

$(VENV5)/.stamp: Makefile | oslibs
	@command -v uv >/dev/null || $(PYTHON) -m pip install -q uv
	test -x $(VENV5)/bin/python || uv venv -q --python $(PYTHON) $(VENV5)
	VIRTUAL_ENV=$(VENV5) uv pip install -q $(PINS5)
	sh .ci/link-checkout $(VENV5)
	touch $@

clean:
	rm -rf dist out
