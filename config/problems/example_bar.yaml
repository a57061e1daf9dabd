# A user's own training problem: the 2-segment uniaxial bar, simulated by an external command.
# Train on it with:  mavguard-train fit --problem config/problems/example_bar.yaml --sampler sac --budget 60 --out bar.mgm
name: example_bar            # shown in reports and stored in the model file
inputs:                      # the input box A, one entry per dimension (physical units)
  - {name: E1, lower: 1.0, upper: 10.0}    # Young's modulus of segment 1
  - {name: E2, lower: 1.0, upper: 10.0}    # Young's modulus of segment 2
qois: [u]                    # quantities of interest, in the order the simulator returns them
limits:                      # go iff every limit holds
  - {qoi: u, kind: max, value: 0.2}        # displacement u <= 0.2; margin = 1 - u / 0.2
simulator:
  # exactly one of python: (module:function called as f(a, eps)) or command: (argv)
  command: [python3, example_bar_sim.py]   # reads {"input", "names", "tolerance"} on stdin, writes {"qois", "cost"?}
  timeout_s: 30              # a run longer than this fails with an error naming its input
  # cwd: .                   # default: this file's folder
truth: training.problems:bar_displacement  # optional noise-free QoIs, so `evaluate` can score the model
cost_model: monte_carlo      # reported (the run's own cost, else wall time) | monte_carlo | iterative
