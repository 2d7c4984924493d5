# A scene file as the world: the shipped SDFormat office (tables whose tops
# overhang their legs, OBJ chairs), crossed south to north under the
# conference table by the shipped iKap planner and the MPC.
#   python -m ikap_drake.diagrams run examples/scenarios/office_scene_file.yaml
world:
  file: ../../ikap_drake/worlds/scenes/office.sdf   # or your .sdf / .urdf / .dmd.yaml
planner: ikap
closed_loop:
  controller: mpc
episode:
  sample: false
  start: [5.0, 1.0, 1.5708]   # x, y (m), yaw (rad)
  goal: [5.0, 7.0]            # x, y (m)
  max_time: 30.0
