"""Your own controller in the loop: a pure-pursuit tracker, evaluated
against the package's PID and MPC with the shipped iKap planner.

``PurePursuit`` below is a plain Drake LeafSystem with the tracker's ports
(``ikap_drake.systems.TRACKER``: inputs ``state`` and ``reference_path``,
output ``actuation``): nothing of the package is subclassed or edited. The
evaluation names it by its import path, ``custom_controller:PurePursuit``
(this file's folder is on ``sys.path`` when it runs), builds it in each
worker with the plant's vehicle model and runs Table I's open-loop tracking
(``--out/tracking/``) and navigation protocol v2 (``--out/navigation-v2/``)
for the three controllers on the same pairs; the tables, plots and results
are those of the built-in controllers.

Example:
    python examples/custom_controller.py --out runs/custom_controller
    python examples/custom_controller.py --quick --out /tmp/custom    # seconds
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np
import torch
from pydrake.common.value import Value
from pydrake.systems.framework import LeafSystem

from ikap_drake.paths import ReferencePath


class PurePursuit(LeafSystem):
    """Pure pursuit at 50 Hz: drive on the arc through the point the plan
    reaches ``lookahead`` seconds from now, at the speed that gets there in
    that time (the model clips speed and curvature to its limits)."""

    def __init__(self, model, lookahead: float = 0.6, period: float = 0.02):
        super().__init__()
        self.model, self.lookahead = model, lookahead
        self.DeclareVectorInputPort("state", 3)
        self.DeclareAbstractInputPort("reference_path", Value(ReferencePath.empty()))
        actuation = self.DeclareDiscreteState(2)
        self.DeclareStateOutputPort("actuation", actuation)
        self.DeclarePeriodicDiscreteUpdateEvent(period, 0.0, self._update)

    def _update(self, context, discrete_state):
        reference = self.GetInputPort("reference_path").Eval(context)
        u = np.zeros(2)
        if not reference.is_empty:
            x, y, yaw = self.GetInputPort("state").Eval(context)
            dx, dy = reference.sample(context.get_time() + self.lookahead)[:2] - (x, y)
            x_B = math.cos(yaw) * dx + math.sin(yaw) * dy  # the target in the body frame
            y_B = -math.sin(yaw) * dx + math.cos(yaw) * dy
            distance2 = x_B * x_B + y_B * y_B
            if distance2 > 1e-6:
                v = math.sqrt(distance2) / self.lookahead
                u = self.model.input_for_twist(torch.tensor(v, dtype=torch.float64),
                                               torch.tensor(2 * y_B * v / distance2,
                                                            dtype=torch.float64)).numpy()
        discrete_state.get_mutable_vector(0).SetFromVector(u)


def main(argv=None) -> int:
    from ikap_drake import evaluation
    from ikap_drake.cli_types import output_dir, positive_int

    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", type=output_dir, default="runs/custom_controller",
                        help="output folder (default runs/custom_controller)")
    parser.add_argument("--quick", action="store_true", help="one pair per env (seconds)")
    parser.add_argument("--workers", type=positive_int, default=2, help="processes (default 2)")
    args = parser.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # `custom_controller` importable
    ikap = Path(evaluation.__file__).parents[1] / "checkpoints" / "ikap_cpu.pt"
    options = ["--planners", f"iKap={ikap}", "--controllers", "pid", "mpc",
               "custom_controller:PurePursuit", "--out", str(args.out), "--workers",
               str(args.workers), *(["--quick", "--quiet"] if args.quick else [])]
    return evaluation.main(["tracking", *options]) or evaluation.main(["navigation-v2", *options])


if __name__ == "__main__":
    sys.exit(main())
