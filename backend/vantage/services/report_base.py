"""The base of the report's models and the small types they share (`services.report_model`)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict


class ReportDoc(BaseModel):
    """A document of the report: every key the report builds is declared, so a key added without its field is
    an error, not a silent drop."""

    model_config = ConfigDict(extra="forbid")


#: A filter's parameters (`vantage.core.filters.FilterSpec.params`): name → number or word.
FilterParams = dict[str, int | float | str | bool]

#: A 4×4 rigid transform, rows; translation mm.
Matrix4 = list[list[float]]
