"""The elbow's swivel angle (chapter 5), on points in one trunk-fixed frame so that it serves the
device and motion capture alike:

- ``angle``: the measured swivel, eq. 1.10 (``measured``; ``swivel_kernel`` for the tick);
- ``mouth``: the mouth-point rule, eq. 5.22-5.24, and its fit, eq. 5.29-5.30;
- ``limits``: the swivel intervals the joint limits allow, section 5.4.1;
- ``predictor``: a per-patient swivel model fitted on the patient's own reaches.
"""

from controller.swivel import limits
from controller.swivel.angle import broadcast_points, measured, swivel_kernel
from controller.swivel.mouth import MouthFit, fit_mouth_point, mouth_rule, wrap
from controller.swivel.predictor import Predictor, fit_predictor

__all__ = [
           "MouthFit",
           "Predictor",
           "broadcast_points",
           "fit_mouth_point",
           "fit_predictor",
           "limits",
           "measured",
           "mouth_rule",
           "swivel_kernel",
           "wrap",
]
