"""ikap_drake: kinematics-aware vision planning (iKap) in PyTorch, PyPose and Drake.

Sub-packages, one concern each:

- :mod:`ikap_drake.kinematics` -- Dubins car and kinematic bicycle on SE(2).
- :mod:`ikap_drake.poses` -- SE(2) pose operations in numpy (the kinematics' twins).
- :mod:`ikap_drake.paths` -- planned paths (:class:`~ikap_drake.paths.ReferencePath`) and
  polyline projection, in numpy.
- :mod:`ikap_drake.mpc` -- batched, differentiable tracking MPC on PyPose's LQR.
"""

__version__ = "0.1.0"
