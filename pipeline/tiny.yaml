# tiny: every stage end to end in minutes on a 2-core CPU. Small data, few iterations: it proves
# the pipeline works, not that the method does (use `kitchen` for a result).
seed: 0
engine:
  workers: 2
