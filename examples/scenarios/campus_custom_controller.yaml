# A user's controller in the loop: the pure-pursuit LeafSystem of
# examples/custom_controller.py, named by its import path, tracks the shipped
# iKap planner on the campus, from a given start pose to a given goal.
#   python -m ikap_drake.diagrams run examples/scenarios/campus_custom_controller.yaml
world:
  family: campus
  seed: 2
planner: ikap
closed_loop:
  controller: custom_controller:PurePursuit
  collision_check: both   # the ESDF and SceneGraph's penetration test of the body
episode:
  sample: false
  start: [9.0, 9.3, -1.77]   # x, y (m), yaw (rad)
  goal: [10.2, -10.0]        # x, y (m)
  max_time: 40.0
python_path: [".."]   # examples/, the folder of custom_controller.py
