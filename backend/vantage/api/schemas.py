"""API response schemas (separate from the ORM models)."""

from __future__ import annotations

import unicodedata
from datetime import datetime
from typing import TYPE_CHECKING, Annotated, Any

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, GetJsonSchemaHandler, create_model, field_validator
from pydantic.json_schema import JsonSchemaValue

from vantage.core.formats import FORMATS, get_format
from vantage.services.placements import COLUMNS as PLACEMENT_COLUMNS

# The session report (GET …/report) and one of its locations, typed beside the service that builds them
# (services sit below the API) and re-exported with the other schemas.
from vantage.services.report_model import Report as Report
from vantage.services.report_model import ReportLocation as ReportLocation


class ImportAccepted(BaseModel):
    session_id: int = Field(examples=[12])
    job_id: str = Field(examples=["3f2a9c0d4b8e4f0e9a7c1d2e3f405162"])
    job_url: str = Field(examples=["/api/v1/jobs/3f2a9c0d4b8e4f0e9a7c1d2e3f405162"])
    session_url: str = Field(examples=["/sessions/12"])


class JobStage(BaseModel):
    stage: str = Field(examples=["detecting the board"], description="a step's text without its counter")
    seconds: float = Field(ge=0, examples=[2.4], description="time spent in the stage so far, s")
    step: str = Field(examples=["detecting the board: 48/48 images"], description="the stage's latest step text")


class JobOut(BaseModel):
    model_config = ConfigDict(from_attributes=True)

    id: str
    kind: str
    session_id: int | None
    status: str = Field(examples=["running"], description="queued | running | done | failed")
    progress: float = Field(ge=0, le=1, examples=[0.42])
    step: str = Field(examples=["detecting the board: 21/48 images"])
    stages: list[JobStage] = Field(default_factory=list, description=(
        "every stage passed so far, in order, with its time — a reader polling less often than stages change "
        "still sees each one"))
    error: str | None = Field(default=None, examples=[None])
    created_at: datetime
    started_at: datetime | None
    finished_at: datetime | None
    worker: str | None = Field(default=None, examples=["cell-3:41207"],
                               description="host:pid of the process that ran (or runs) the job; null while queued")

    @field_validator("stages", mode="before")
    @classmethod
    def _none_is_no_stages(cls, value: object) -> object:
        return [] if value is None else value


class LocationSummary(BaseModel):
    label: str
    d_mm: float
    is_reference: bool
    delta_y_mean_mm: float | None = Field(description="ΔY, mean over views, mm")
    delta_y_sum_mm: float | None = Field(description="ΔY, sum over views, mm")
    n_views: int | None
    overall_error_mm: float | None
    rms_px: float | None


class SessionOut(BaseModel):
    id: int
    name: str
    notes: str
    created_at: datetime
    camera: str
    board: str
    is_demo: bool
    locations: list[LocationSummary]


#: One placement as the API returns it: the fields of the placements column table, in its order. The model is
#: built from the table at import time; the type checker sees a plain model (it cannot follow create_model).
if TYPE_CHECKING:
    class PlacementOut(BaseModel):
        model_config = ConfigDict(from_attributes=True)
else:
    PlacementOut = create_model(
        "PlacementOut", __config__=ConfigDict(from_attributes=True),
        **{c.name: (c.type | None if c.nullable else c.type,
                    Field(description=c.description, examples=None if c.example is None else [c.example]))
           for c in PLACEMENT_COLUMNS})


class PlacementPage(BaseModel):
    total: int
    offset: int
    limit: int
    rows: list[PlacementOut]


class ErrorOut(BaseModel):
    """The body of every 4xx (see `vantage.api.errors`)."""

    detail: str | list[dict[str, Any]] = Field(
        description="what was wrong and what was expected; for a malformed request, FastAPI's list of field errors",
        examples=["session 12 does not exist"])
    error: str | None = Field(default=None, description="the error kind", examples=["NotFoundError"])
    singular_values: list[float] | None = Field(default=None, description="DegenerateGeometryError's evidence")


_ERROR_DESCRIPTIONS = {
    400: "the request cannot be carried out as asked",
    401: "VANTAGE_TOKEN is set and the request has no valid bearer token or login cookie",
    403: "a cookie-authenticated change without the X-Requested-With header, or from another origin",
    404: "the session, location, job or image does not exist",
    409: "the request clashes with the current state",
    413: "the upload is over VANTAGE_MAX_UPLOAD_MB (any other request body: over 16 MiB)",
    421: "no token is set and the Host header names a host this server is not bound to (VANTAGE_ALLOWED_HOSTS)",
    422: "invalid input: the message names the field and what was expected",
    503: "the server cannot do it now (database locked, data folder read-only, a plan past its time limit); "
         "Retry-After says when to try again",
    507: "the disk of the data folder is full; nothing was stored",
}


def error_responses(*codes: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` entries documenting these 4xx statuses with the `ErrorOut` body."""
    return {code: {"model": ErrorOut, "description": _ERROR_DESCRIPTIONS[code]} for code in codes}


#: What any route behind the access check may answer besides its own statuses.
AUTH_ERRORS = (401, 403)


class SessionPatch(BaseModel):
    """A session's new name and/or notes; a field left out is unchanged."""

    model_config = ConfigDict(extra="forbid")

    name: str | None = Field(default=None, min_length=1, max_length=200,
                             description="1–200 characters, not only spaces, no control characters",
                             examples=["rail test 7, camera 1.5 m above"])
    notes: str | None = Field(default=None, max_length=20_000, description="free text (line breaks allowed; no NUL)",
                              examples=["lens refocused"])

    @field_validator("name")
    @classmethod
    def _name(cls, v: str | None) -> str | None:
        if v is not None:
            if not v.strip():
                raise ValueError("the name must not be empty or only spaces")
            if any(unicodedata.category(c) == "Cc" for c in v):
                raise ValueError("the name must not contain control characters (tabs, line breaks, NUL)")
        return v

    @field_validator("notes")
    @classmethod
    def _notes(cls, v: str | None) -> str | None:
        if v is not None and "\x00" in v:
            raise ValueError("the notes must not contain NUL characters")
        return v


class ExcludeIn(BaseModel):
    stops: list[str] = Field(description="stop ids to exclude; the rest are included", examples=[["03", "07"]])


def _registered_format(name: str) -> str:
    get_format(name)  # InvalidInputError (a ValueError: a 422 naming the registered formats) otherwise
    return name


#: A camera-model format's name: any format in the registry (`vantage.core.formats.registry`), checked
#: when the request arrives; the schema lists those registered when the OpenAPI document is built.
class _RegisteredFormats:
    """JSON-schema metadata: `enum` is the registry's formats at the time the schema is built."""

    def __get_pydantic_json_schema__(self, core_schema: Any, handler: GetJsonSchemaHandler) -> JsonSchemaValue:
        return {**handler(core_schema), "enum": list(FORMATS)}


FormatName = Annotated[str, AfterValidator(_registered_format), _RegisteredFormats()]


class ResolveAccepted(BaseModel):
    """A queued re-solve after an exclusion: poll `job_url`; the session's report has the result once done."""

    session_id: int = Field(examples=[12])
    label: str = Field(examples=["LOC2"])
    excluded: list[str] = Field(description="the stops the re-solve leaves out (all others are included)",
                                examples=[["03", "07"]])
    job_id: str = Field(examples=["3f2a9c0d4b8e4f0e9a7c1d2e3f405162"])
    job_url: str = Field(examples=["/api/v1/jobs/3f2a9c0d4b8e4f0e9a7c1d2e3f405162"])
    session_url: str = Field(examples=["/sessions/12"])
