"""Trajectory prediction of a non-cooperative agent from noisy positions (DESIGN §4, steps 2-3).

Three filterpy predictors share one interface, :class:`Predictor`, one per file:

* ``cv`` (:class:`ConstantVelocityPredictor`): a linear ``KalmanFilter`` on ``[x, y, vx, vy]``.
* ``ukf`` (:class:`UnicyclePredictor`): an ``UnscentedKalmanFilter`` on the CTRV
  (unicycle with constant speed and turn rate) state ``[x, y, v, theta, omega]``.
* ``imm`` (:class:`IMMPredictor`): an ``IMMEstimator`` mixing a constant-velocity
  mode and a CTRV mode.

Defaults were tuned on a 10 m/s agent with 0.5 m noise at 10 Hz (see
``tests/test_prediction.py`` for measured errors): "imm" is as accurate as
"cv" on straight runs and follows turns; "ukf" follows turns best but pays
for its turn-rate noise on straight runs.
"""

from policies.prediction.base import MIN_MEAS_STD_M, Prediction, Predictor
from policies.prediction.cv import ConstantVelocityPredictor
from policies.prediction.imm import IMMPredictor
from policies.prediction.polar import ctrv_move, cv_move
from policies.prediction.registry import PREDICTORS, make_predictor, predictor_names
from policies.prediction.ukf import UnicyclePredictor

PREDICTOR_KINDS = predictor_names()

__all__ = [
    "MIN_MEAS_STD_M",
    "PREDICTORS",
    "PREDICTOR_KINDS",
    "ConstantVelocityPredictor",
    "IMMPredictor",
    "Prediction",
    "Predictor",
    "UnicyclePredictor",
    "ctrv_move",
    "cv_move",
    "make_predictor",
    "predictor_names",
]
