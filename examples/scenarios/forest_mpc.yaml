# The shipped iKap planner and the MPC in a forest, from a drawn start/goal pair.
#   python -m ikap_drake.diagrams run examples/scenarios/forest_mpc.yaml --out runs/forest_mpc
# Fields left out take their defaults (python -m ikap_drake.diagrams print-scenario).
world:
  family: forest
  seed: 7
  size: 30.0
planner: ikap
closed_loop:
  controller: mpc
episode:
  sample: true
  seed: 7
  min_distance: 10.0
  max_time: 40.0
