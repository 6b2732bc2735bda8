"""Predictors by name: adding one is a file with its class and one entry in :data:`PREDICTORS`."""

from __future__ import annotations

import inspect

from darrms_env.checks import choice, known_names
from policies.prediction.base import Predictor
from policies.prediction.cv import ConstantVelocityPredictor
from policies.prediction.imm import IMMPredictor
from policies.prediction.ukf import UnicyclePredictor

PREDICTORS: dict[str, type] = {"cv": ConstantVelocityPredictor, "ukf": UnicyclePredictor, "imm": IMMPredictor}


def predictor_names() -> tuple[str, ...]:
    """The registered predictor names, for ``DarrmsParams.predictor`` and messages."""
    return tuple(PREDICTORS)


def make_predictor(kind: str, meas_std_m: float = 0.5, vel_std_m_s: float = 0.5, **kw: float) -> Predictor:
    """Build a predictor by name (:data:`PREDICTORS`); ``kw`` go to its constructor.

    ``meas_std_m`` and ``vel_std_m_s`` are the sensor's stated position and
    velocity noise (the env config's ``pos_noise_std``, ``vel_noise_std``); 0 is
    allowed and floored at ``MIN_MEAS_STD_M``. Unknown names or constructor parameters raise ``ValueError``.
    """
    choice("predictor", kind, predictor_names())
    known = set(inspect.signature(PREDICTORS[kind]).parameters) - {"meas_std_m", "vel_std_m_s"}
    known_names(f"{kind!r} predictor parameter(s)", kw, known)
    return PREDICTORS[kind](meas_std_m=meas_std_m, vel_std_m_s=vel_std_m_s, **kw)
