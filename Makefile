# Set-up is part of every target: a fresh clone needs only `make test` or `make demo`.
PY      ?= python3.11
VENV    := .venv
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed

.PHONY: test demo venv clean

$(BIN)/python:
	$(PY) -m venv $(VENV) || python3 -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip

# Everything: the daemon plus the train extra (torch, scikit-learn, ...) and the test tools.
# torch first, pinned to the CPU build: a bare torch requirement pulls a CUDA build of several GB.
# (A companion computer needs only `pip install .`: see README, "Install".)
$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/pip install --quiet "torch==2.13.0"
	$(BIN)/pip install --quiet -e ".[train,test,gcs,anchors,dask]"
	touch $(STAMP)

venv: $(STAMP)

# The whole suite in one pytest-xdist run on NPROC workers (one more than the cores: the extra one
# fills the real-time tests' waits), a test file whole on one worker so its module fixtures (a fit,
# a flight) are built once, one BLAS/OpenMP thread each (workers with two threads each on two cores
# wait on each other's spinning threads). The `realtime` tests (live flights, MAVProxy, run
# timeouts) share the workers with the CPU-bound rest: they judge delays by the vehicle's and the
# simulator's clocks, and they passed with both cores busy (Dec 2026, 2 cores: 532 s in two parts,
# the realtime ones apart; 424 s on 2 workers, 381-505 s on 3; on a faster machine of the same
# kind, 193-352 s on 3 in five runs). The 25 slowest tests are listed, so a CI log shows where the
# time goes.
THREADS := OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
NPROC   ?= $(shell echo $$(( $$(nproc 2>/dev/null || echo 1) + 1 )))
test: $(STAMP)
	$(THREADS) $(BIN)/python -m pytest -q --durations=25 -n $(NPROC) --dist loadfile

demo: $(STAMP)
	$(BIN)/python examples/demo.py

clean:
	rm -rf $(VENV) build *.egg-info reports
