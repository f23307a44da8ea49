# Two commands do all the set-up on a fresh machine:
#   make run    - install into .venv, then the fine-stage step: both daemons, the step job requested over the bus
#   make test   - install into .venv with the test extras, then run the whole test suite
#   make identify - identify G through the bus for Fig. 13's L_fx, Bode plots and the model check in results/identify
#   make contour  - the XY table's four control configurations on the circle, table and plots in results/contour
#   make friction-id - identify the XY table's friction through the bus, results/friction_id
#   make backlash - the backlash pair's four cases (free/contact x conventional/proposed), table and plots in results/backlash
#   make backlash-sweep - the backlash pair over command delay x control period, results/backlash_sweep
#   make identify-backlash - identify the backlash pair's slave motors (gear locked) through the bus, results/identify_backlash
#   make dual-stage - the dual stage's fine steps, move, circles and gain scheduling over nine poses, results/dual_stage
#   make identify-dual-stage - identify the dual stage's fine dynamics at home through the bus against eq (10), results/identify_dual_stage
#   make identify-xy - identify the XY table's axes through the bus against K/(s(tau s + 1)), results/identify_xy
#   make test-vcan - the integration suite on real SocketCAN (vcan0), in a VM if this kernel has none
#   make benchmark-bus - the lean bus's per-frame cost and round trip beside the raw socket floor and udp_multicast
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: run test test-vcan install benchmark benchmark-bus identify identify-xy contour friction-id backlash backlash-sweep identify-backlash dual-stage identify-dual-stage

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Installed once, and again only when pyproject.toml changes; `make install` forces it.
STAMP := $(VENV)/.installed
PIP := $(BIN)/pip -qq --disable-pip-version-check

$(STAMP): pyproject.toml | $(BIN)/python
	$(PIP) install -e '.[test]'
	touch $@

install: | $(BIN)/python
	rm -f $(STAMP)
	$(MAKE) --no-print-directory $(STAMP)

run: $(STAMP)
	$(BIN)/canrig run step --out results

identify: $(STAMP)
	$(BIN)/canrig run identify --out results/identify --check

identify-xy: $(STAMP)
	$(BIN)/canrig run identify --emulator-config rigs/xy_table/emulator.toml --config rigs/xy_table/identify.toml --out results/identify_xy --check

contour: $(STAMP)
	$(BIN)/canrig run contour --out results/contour

friction-id: $(STAMP)
	$(BIN)/canrig run friction-id --out results/friction_id

backlash: $(STAMP)
	$(BIN)/canrig run backlash --out results/backlash

backlash-sweep: $(STAMP)
	$(BIN)/canrig run backlash-sweep --out results/backlash_sweep

identify-backlash: $(STAMP)
	$(BIN)/canrig run identify --emulator-config rigs/backlash_pair/emulator.toml --config rigs/backlash_pair/identify.toml --out results/identify_backlash --check

dual-stage: $(STAMP)
	$(BIN)/canrig run dual-stage --schedule --out results/dual_stage

identify-dual-stage: $(STAMP)
	$(BIN)/canrig run identify --emulator-config rigs/dual_stage/emulator.toml --config rigs/dual_stage/identify.toml --out results/identify_dual_stage --check

test: $(STAMP)
	$(BIN)/python -m pytest -q

# In the VM Python runs 15-35x slower: the suite takes about 10 min there; the timeout bounds a hang.
test-vcan: $(STAMP)
	scripts/with-vcan --timeout 1800 --env CANRIG_REQUIRE_VCAN=1 -- $(BIN)/python -m pytest -q -rs -m vcan --basetemp=results/vcan-tmp --junitxml=results/vcan-junit.xml

benchmark: $(STAMP)
	$(BIN)/canrig benchmark

benchmark-bus: $(STAMP)
	$(BIN)/python -m benchmarks.leanbus_benchmark
