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

# The suite in two parts. First every test not judged by the wall clock, on one pytest-xdist
# worker per core; a test file runs whole on one worker, so its module fixtures (a fit, a flight)
# are built once; one BLAS/OpenMP thread each, as two workers with two threads each on two cores
# wait on each other's spinning threads. Then the `realtime` tests (live flights, MAVProxy, run
# timeouts), two files at a time and none of the CPU-bound rest beside them: they judge delays by
# the vehicle's and the simulator's clocks, and they passed so with a busy loop on one of the two
# cores (271 s one at a time, 175-178 s two at a time). Both parts always run; either failing
# fails. Each lists its 15 slowest tests, so a CI log shows where the time goes.
THREADS := OMP_NUM_THREADS=1 MKL_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1
test: $(STAMP)
	$(THREADS) $(BIN)/python -m pytest -q --durations=15 -n auto --dist loadfile -m "not realtime"; a=$$?; \
	$(THREADS) $(BIN)/python -m pytest -q --durations=15 -n 2 --dist loadfile -m realtime; b=$$?; \
	test $$a -eq 0 && test $$b -eq 0

demo: $(STAMP)
	$(BIN)/python examples/demo.py

clean:
	rm -rf $(VENV) build *.egg-info reports
