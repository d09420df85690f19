"""The base of the report's models and the small types they share (`services.report_model`).

A report document is built two ways. The report's own code builds it from keyword arguments: there every key
must be declared (`extra="forbid"`), so a key added without its field is an error, not a silent drop. Parts
of it are read back from JSON columns an earlier version may have written (the analysis options, the
hand-eye result, the stored uncertainty, verdict and filter study): `read_stored` validates those with
the keys the current models no longer name left out and logged, so an old session keeps its report.
"""

from __future__ import annotations

import functools
import logging
from typing import Any, ClassVar, TypeVar

from pydantic import AliasChoices, BaseModel, ConfigDict, ValidationInfo, model_validator

log = logging.getLogger(__name__)

#: The validation context key that marks a document read from the database (`read_stored`): its value collects
#: the keys left out, as "Model.key".
STORED = "vantage_stored_document"


class ReportDoc(BaseModel):
    """A document of the report: every key the report builds is declared, so a key added without its field is
    an error, not a silent drop (a document read back from the database: `read_stored`)."""

    model_config = ConfigDict(extra="forbid")

    #: Whether `read_stored` leaves out the keys this model does not name. False for a model that is one member of
    #: a union whose other member holds those keys (`NoVerdict` beside `Verdict`): pydantic tries every member of
    #: a union, so dropping them here would log a full verdict's keys as unknown, and would turn a stored verdict
    #: that fails its own model into an empty one instead of an error.
    drops_stored_keys: ClassVar[bool] = True

    @model_validator(mode="before")
    @classmethod
    def _drop_unknown_stored_keys(cls, data: Any, info: ValidationInfo) -> Any:
        """Under `read_stored` only: `data` without the keys this model does not name (collected for the log)."""
        dropped = info.context.get(STORED) if isinstance(info.context, dict) else None
        if not cls.drops_stored_keys or not isinstance(dropped, set) or not isinstance(data, dict):
            return data
        known = _keys_of(cls)
        dropped.update(f"{cls.__name__}.{k}" for k in data if k not in known)
        return {k: v for k, v in data.items() if k in known}


@functools.cache
def _keys_of(model: type[BaseModel]) -> frozenset[str]:
    """Every key `model` accepts on input: its field names and their aliases."""
    keys: set[str] = set()
    for name, f in model.model_fields.items():
        keys.add(name)
        if f.alias:
            keys.add(f.alias)
        if isinstance(f.validation_alias, str):
            keys.add(f.validation_alias)
        elif isinstance(f.validation_alias, AliasChoices):
            keys.update(c for c in f.validation_alias.choices if isinstance(c, str))
    return frozenset(keys)


Doc = TypeVar("Doc", bound=ReportDoc)


def read_stored(model: type[Doc], doc: Any, where: str) -> Doc:
    """`doc` (JSON read from a database column) validated into `model`, the keys the current models do not name
    (at any depth) left out and logged under `where` ("the hand-eye result of location L1"). Every declared
    field is still checked: a missing or mistyped one raises pydantic's ValidationError as before."""
    dropped: set[str] = set()
    out = model.model_validate(doc, context={STORED: dropped})
    if dropped:
        log.warning("%s: ignoring key(s) %s, which the current report does not name (stored by another version "
                    "of Vantage)", where, ", ".join(sorted(dropped)))
    return out


#: A filter's parameters (`vantage.core.filters.FilterSpec.params`): name → number or word.
FilterParams = dict[str, int | float | str | bool]

#: A 4×4 rigid transform, rows; translation mm.
Matrix4 = list[list[float]]
