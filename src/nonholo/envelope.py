"""Slip-safe speed envelopes: the largest speed scale of a profile that keeps every wheel's
friction inside its cone (and every wheel on the floor), with its derivatives."""

from ._analyses.envelope import AFFINE_RTOL as AFFINE_RTOL
from ._analyses.envelope import CAUSES as CAUSES
from ._analyses.envelope import ENVELOPE_STATUS as ENVELOPE_STATUS
from ._analyses.envelope import MAX_ITERATIONS as MAX_ITERATIONS
from ._analyses.envelope import SATURATED_WIDTHS as SATURATED_WIDTHS
from ._analyses.envelope import AffineLoads as AffineLoads
from ._analyses.envelope import ClosedForm as ClosedForm
from ._analyses.envelope import Envelope as Envelope
from ._analyses.envelope import affine_loads as affine_loads
from ._analyses.envelope import closed_form_envelope as closed_form_envelope
from ._analyses.envelope import derivative_only_where as derivative_only_where
from ._analyses.envelope import envelope_on_family as envelope_on_family
from ._analyses.envelope import limit_margin as limit_margin
from ._analyses.envelope import sampled_margin as sampled_margin
from ._analyses.envelope import slip_margin as slip_margin
from ._analyses.envelope import speed_envelope as speed_envelope

__all__ = [
    "AFFINE_RTOL",
    "AffineLoads",
    "CAUSES",
    "ClosedForm",
    "ENVELOPE_STATUS",
    "Envelope",
    "MAX_ITERATIONS",
    "SATURATED_WIDTHS",
    "affine_loads",
    "closed_form_envelope",
    "derivative_only_where",
    "envelope_on_family",
    "limit_margin",
    "sampled_margin",
    "slip_margin",
    "speed_envelope",
]
