# A user problem with a Python-callable simulator (tests/test_problem_spec.py puts this folder on sys.path).
name: python_bar
inputs:
  - {name: E1, lower: 1.0, upper: 10.0}
  - {name: E2, lower: 1.0, upper: 10.0}
qois: [u]
limits:
  - {qoi: u, kind: max, value: 0.2}
simulator:
  python: mg_test_simulators:bar
truth: mg_test_simulators:truth
