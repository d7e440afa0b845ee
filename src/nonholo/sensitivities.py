"""Sensitivities of run metrics and time series to robot, path and profile parameters
(forward- or reverse-mode derivatives of the summaries)."""

from ._analyses.sensitivities import EXTERNAL_METRICS as EXTERNAL_METRICS
from ._analyses.sensitivities import TABLE_COLUMNS as TABLE_COLUMNS
from ._analyses.sensitivities import base_values as base_values
from ._analyses.sensitivities import choose_mode as choose_mode
from ._analyses.sensitivities import default_metrics as default_metrics
from ._analyses.sensitivities import default_params as default_params
from ._analyses.sensitivities import from_plan as from_plan
from ._analyses.sensitivities import jacobian as jacobian
from ._analyses.sensitivities import metric_names as metric_names
from ._analyses.sensitivities import metric_units as metric_units
from ._analyses.sensitivities import num_samples as num_samples
from ._analyses.sensitivities import sensitivities as sensitivities
from ._analyses.sensitivities import series_jacobian as series_jacobian
from ._analyses.sensitivities import settings_for as settings_for
from ._analyses.sensitivities import summary_metrics as summary_metrics
from ._analyses.sensitivities import table_rows as table_rows
from ._analyses.sensitivities import validate as validate

__all__ = [
    "EXTERNAL_METRICS",
    "TABLE_COLUMNS",
    "base_values",
    "choose_mode",
    "default_metrics",
    "default_params",
    "from_plan",
    "jacobian",
    "metric_names",
    "metric_units",
    "num_samples",
    "sensitivities",
    "series_jacobian",
    "settings_for",
    "summary_metrics",
    "table_rows",
    "validate",
]
