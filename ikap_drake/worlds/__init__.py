"""Procedural worlds and scene files, their signed distance maps and start/goal sampling.

- :class:`World` (with :class:`Box` and :class:`Cylinder` prisms and
  :class:`TriangleMesh` solids on a ground plane, within a height band),
  JSON :func:`save_world` / :func:`load_world`, and
  :func:`register_world` (or :func:`obstacle_instances` and
  :func:`perception_instances`) into a Drake ``SceneGraph``.
- :func:`make_world` with the four seeded families of :data:`WORLD_FAMILIES`:
  forest, garage, indoor, campus.
- :func:`load_scene` (SDFormat, URDF, model directives, read by Drake's
  parser), :func:`save_scene_sdf` and the shipped scenes of :data:`SCENE_DIR`.
- :class:`Esdf`, :func:`compute_esdf`, :func:`crop_esdf` (numpy) and
  :func:`sample_esdf` (differentiable torch lookup for training costs).
- :func:`make_planning_grid`, :func:`astar` and :func:`sample_start_goal` for
  a round robot of :data:`DEFAULT_ROBOT_RADIUS` meters; :func:`geodesic_grid`,
  :func:`shortest_path` and :func:`geodesic_length`: any-angle shortest
  paths (Theta*) in its free space.
- :class:`KinematicPlanner` (:class:`KinematicPath`, :func:`dubins_to_point`):
  shortest forward paths of bounded curvature on the ESDF (hybrid A*).
"""

from ikap_drake.worlds._esdf import (DEFAULT_ESDF_RESOLUTION, Esdf, compute_esdf, crop_esdf,
                                     sample_esdf)
from ikap_drake.worlds._families import (DEFAULT_WORLD_SIZE, MAX_WORLD_SIZE, WORLD_FAMILIES,
                                         make_world)
from ikap_drake.worlds._kinematic_planning import (KinematicPath, KinematicPlanner,
                                                   dubins_to_point)
from ikap_drake.worlds._planning import (DEFAULT_ROBOT_RADIUS, PlanningGrid, StartGoal, astar,
                                         make_planning_grid, sample_start_goal)
from ikap_drake.worlds._scene import (CYLINDER_SIDES, WorldGeometry, obstacle_instances,
                                      perception_instances, register_world)
from ikap_drake.worlds._scene_files import (SCENE_CYLINDER_SIDES, SCENE_DIR, SCENE_SUFFIXES,
                                            is_scene_file, load_scene, read_world,
                                            save_scene_sdf)
from ikap_drake.worlds._shortest_path import geodesic_grid, geodesic_length, shortest_path
from ikap_drake.worlds._world import (DEFAULT_HEIGHT_BAND, Box, Cylinder, TriangleMesh, World,
                                      load_world, save_world)

__all__ = [
    "Box", "CYLINDER_SIDES", "Cylinder", "DEFAULT_ESDF_RESOLUTION", "DEFAULT_HEIGHT_BAND",
    "DEFAULT_ROBOT_RADIUS", "DEFAULT_WORLD_SIZE", "Esdf", "KinematicPath", "KinematicPlanner",
    "MAX_WORLD_SIZE", "PlanningGrid",
    "SCENE_CYLINDER_SIDES", "SCENE_DIR", "SCENE_SUFFIXES", "StartGoal", "TriangleMesh",
    "WORLD_FAMILIES", "World", "WorldGeometry", "astar", "compute_esdf", "crop_esdf",
    "dubins_to_point", "geodesic_grid", "geodesic_length", "is_scene_file", "load_scene",
    "load_world", "make_planning_grid", "make_world", "obstacle_instances",
    "perception_instances", "read_world", "register_world", "sample_esdf", "sample_start_goal",
    "save_scene_sdf", "save_world", "shortest_path",
]
