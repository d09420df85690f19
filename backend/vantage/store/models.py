"""SQLAlchemy 2 models for the whole Vantage domain (see README "Conventions").

Units: every length is millimetres, every angle radians, pixel coordinates follow OpenCV (origin at the
centre of the top-left pixel). Small arrays (rvec, corners, distortion) are JSON lists so the schema is
the same on SQLite and PostgreSQL. Derived results that the placements query filters on (ΔY, errors)
are denormalised onto `CameraLocation` so the query stays one indexed table scan.
"""

from __future__ import annotations

import enum
import uuid
from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    Connection,
    DateTime,
    Dialect,
    Enum,
    Float,
    ForeignKey,
    Index,
    Integer,
    MetaData,
    String,
    Text,
    TypeDecorator,
    UniqueConstraint,
    event,
    select,
    text,
    update,
)
from sqlalchemy.orm import DeclarativeBase, Mapped, attributes, mapped_column, relationship

from vantage.store.arrays import PointArray

NAMING_CONVENTION = {
    "ix": "ix_%(column_0_label)s",
    "uq": "uq_%(table_name)s_%(column_0_N_name)s",
    "ck": "ck_%(table_name)s_%(constraint_name)s",
    "fk": "fk_%(table_name)s_%(column_0_name)s_%(referred_table_name)s",
    "pk": "pk_%(table_name)s",
}


def utcnow() -> datetime:
    """Timezone-aware now in UTC (SQLite's func.now() would be naive)."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """A timezone-aware datetime stored as UTC on both backends.

    SQLite has no time zone type: SQLAlchemy writes the wall-clock digits of an aware value and reads a naive
    one back. This converts every value to UTC on the way in (naive values are taken to be UTC already) and
    marks it UTC on the way out, so SQLite and PostgreSQL return the same aware datetime.
    """

    impl = DateTime(timezone=True)
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        return value.replace(tzinfo=UTC) if value.tzinfo is None else value.astimezone(UTC)


def new_job_id() -> str:
    return uuid.uuid4().hex


class Base(DeclarativeBase):
    metadata = MetaData(naming_convention=NAMING_CONVENTION)
    type_annotation_map = {dict[str, Any]: JSON, list[Any]: JSON}


class EdgePairing(enum.StrEnum):
    """Which board edges Δy compares (README "Conventions", paper eq. 1).

    ``x_edges``: p1, p2 on the x = 0 edge, p3, p4 on the x = W edge (default).
    ``y_edges``: p1, p2 on the y = 0 edge, p3, p4 on the y = H edge.
    """

    X_EDGES = "x_edges"
    Y_EDGES = "y_edges"


class CalibrationSource(enum.StrEnum):
    IMAGES = "images"
    IMPORTED = "imported"


class SessionStatus(enum.StrEnum):
    """`importing` while its import job runs (hidden from lists); `ready` once committed whole."""

    IMPORTING = "importing"
    READY = "ready"


class JobStatus(enum.StrEnum):
    QUEUED = "queued"
    RUNNING = "running"
    DONE = "done"
    FAILED = "failed"


def _enum(cls: type[enum.StrEnum]) -> Enum:
    # Stored as plain strings (no native ENUM type) so adding a member needs no ALTER TYPE.
    return Enum(cls, native_enum=False, length=32, values_callable=lambda e: [m.value for m in e])


class BoardSpec(Base):
    """A checkerboard: inner-corner grid, square size and the ΔY corner labelling it is scored with."""

    __tablename__ = "board_spec"
    # The placements board filter (cols × rows, optionally the square) finds its boards here: every import
    # makes its own board row, so there are as many boards as sessions.
    __table_args__ = (Index("ix_board_spec_cols_rows_square_mm", "cols", "rows", "square_mm"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), default="")
    cols: Mapped[int] = mapped_column(Integer, doc="inner corners along the board x axis")
    rows: Mapped[int] = mapped_column(Integer, doc="inner corners along the board y axis")
    square_mm: Mapped[float] = mapped_column(Float)
    pairing: Mapped[EdgePairing] = mapped_column(_enum(EdgePairing), default=EdgePairing.X_EDGES)
    use_outline: Mapped[bool] = mapped_column(Boolean, default=False)
    outline_width_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    outline_height_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    target_type: Mapped[str] = mapped_column(String(20), default="chessboard", server_default="chessboard",
                                             doc="chessboard, charuco or aprilgrid (vantage.core.targets)")
    target: Mapped[dict[str, Any] | None] = mapped_column(
        JSON, nullable=True, doc="the fields of board.type beyond the chessboard's (dictionary, marker_mm, …)")


class Camera(Base):
    """A physical camera (body + lens) used in one or more sessions."""

    __tablename__ = "camera"

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), index=True)
    width_px: Mapped[int | None] = mapped_column(Integer, nullable=True)
    height_px: Mapped[int | None] = mapped_column(Integer, nullable=True)
    pixel_size_um: Mapped[float | None] = mapped_column(Float, nullable=True)
    lens_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    serial: Mapped[str | None] = mapped_column(String(200), nullable=True)


class Session(Base):
    """One experiment: a camera, a board, a robot motion, several candidate camera locations."""

    __tablename__ = "session"
    # Every placements query filters status = 'ready' and, by default, sorts by created_at (newest first):
    # this index serves both, so a page of the newest placements stops after its rows, and date ranges
    # are a range scan (SQLite otherwise chose ix_session_status, which every row matches, and sorted).
    # sqlite_autoincrement: an id is never handed out twice, also after the newest session is deleted
    # (PostgreSQL's sequences never do).
    __table_args__ = (Index("ix_session_status_created_at", "status", "created_at"), {"sqlite_autoincrement": True})

    id: Mapped[int] = mapped_column(primary_key=True)
    name: Mapped[str] = mapped_column(String(200), index=True)
    notes: Mapped[str] = mapped_column(Text, default="")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow, index=True)
    is_demo: Mapped[bool] = mapped_column(Boolean, default=False)
    status: Mapped[SessionStatus] = mapped_column(
        _enum(SessionStatus), default=SessionStatus.READY, server_default=SessionStatus.READY.value, index=True,
    )
    analysis: Mapped[dict[str, Any]] = mapped_column(
        JSON, default=dict, doc="analysis options of session.json (distortion model, detector, …)",
    )
    # Indexed: the placements count goes from the boards or cameras a filter matches to their sessions.
    board_spec_id: Mapped[int] = mapped_column(ForeignKey("board_spec.id", ondelete="RESTRICT"), index=True)
    camera_id: Mapped[int] = mapped_column(ForeignKey("camera.id", ondelete="RESTRICT"), index=True)

    board_spec: Mapped[BoardSpec] = relationship()
    camera: Mapped[Camera] = relationship()
    locations: Mapped[list[CameraLocation]] = relationship(
        back_populates="session", cascade="all, delete-orphan", passive_deletes=True,
        order_by="CameraLocation.d_mm",
    )
    tracker_readings: Mapped[list[TrackerReading]] = relationship(
        back_populates="session", cascade="all, delete-orphan", passive_deletes=True,
    )
    # The robot of robot.csv (session.json "robot"): its name and the rotation convention its file used.
    robot_name: Mapped[str | None] = mapped_column(String(200), nullable=True)
    robot_rotation: Mapped[str | None] = mapped_column(String(32), nullable=True)
    # eye_to_hand (the camera stands still) or eye_in_hand (it rides on the flange); None: eye_to_hand
    robot_mount: Mapped[str | None] = mapped_column(String(16), nullable=True)
    robot_poses: Mapped[list[RobotPose]] = relationship(
        back_populates="session", cascade="all, delete-orphan", passive_deletes=True, order_by="RobotPose.stop_id",
    )


class CameraLocation(Base):
    """A candidate camera placement: distance d along the rail from the reference (mm)."""

    __tablename__ = "camera_location"
    # The placements count reads only these indexes (each also holds the row id): a filtered error or ΔY
    # range is one range scan that yields the session ids too, and per session the error range is one probe.
    __table_args__ = (
        UniqueConstraint("session_id", "label"),
        Index("ix_camera_location_session_id_overall_error_mm", "session_id", "overall_error_mm"),
        Index("ix_camera_location_overall_error_mm_session_id", "overall_error_mm", "session_id"),
        Index("ix_camera_location_delta_y_mean_mm_session_id", "delta_y_mean_mm", "session_id"),
        Index("ix_camera_location_handeye_overall_mm_session_id", "handeye_overall_mm", "session_id"),
        # The placements count of a board filter (with an error range): one range scan, index entries only.
        Index("ix_camera_location_board_cols_board_rows_overall_error_mm", "board_cols", "board_rows",
              "overall_error_mm", "board_square_mm"),
        {"sqlite_autoincrement": True},  # ids never reused (see Session)
    )

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("session.id", ondelete="CASCADE"))
    label: Mapped[str] = mapped_column(String(64))
    d_mm: Mapped[float] = mapped_column(Float)
    is_reference: Mapped[bool] = mapped_column(Boolean, default=False)
    # Optional measured optical-centre position (world/tracker frame, mm).
    position_x_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    position_y_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    position_z_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    # Denormalised results (filled by analysis): ΔY as the sum and the mean over views (mm).
    delta_y_sum_mm: Mapped[float | None] = mapped_column(Float, nullable=True, index=True)
    delta_y_mean_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    n_views: Mapped[int | None] = mapped_column(Integer, nullable=True)
    overall_error_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    rms_px: Mapped[float | None] = mapped_column(Float, nullable=True)
    # The filter study of the location's bursts (vantage.services.analysis.filter_study_dict) and the
    # name of the filter it recommends (placements can filter on it).
    filter_study: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    best_filter: Mapped[str | None] = mapped_column(String(80), nullable=True)
    # Resampled uncertainty and the intrinsics decision (vantage.services.analysis.uncertainty_dict): σ of
    # ΔY (mm) and of the overall error (mm), jackknife σ of the intrinsics (px), the intrinsics mode, the
    # location's own intrinsics and their consistency with the shared ones. None: analysed before it existed.
    uncertainty: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True)
    # Robot-based detection error of the hand-eye calibration (mean ‖e‖, base frame, mm), for placements.
    handeye_overall_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    # The session's board (inner corners, square mm), a copy of its board_spec row the store writes with the
    # row (`_copy_board`, below), so that the placements count of a board filter needs no join.
    board_cols: Mapped[int] = mapped_column(Integer)
    board_rows: Mapped[int] = mapped_column(Integer)
    board_square_mm: Mapped[float] = mapped_column(Float)

    session: Mapped[Session] = relationship(back_populates="locations")
    hand_eye: Mapped[HandEye | None] = relationship(
        back_populates="location", cascade="all, delete-orphan", passive_deletes=True, uselist=False,
    )
    calibration: Mapped[Calibration | None] = relationship(
        back_populates="location", cascade="all, delete-orphan", passive_deletes=True, uselist=False,
    )
    views: Mapped[list[View]] = relationship(
        back_populates="location", cascade="all, delete-orphan", passive_deletes=True,
        order_by="View.stop_id",
    )
    burst_frames: Mapped[list[BurstFrame]] = relationship(
        cascade="all, delete-orphan", passive_deletes=True,
    )
    registrations: Mapped[list[Registration]] = relationship(
        back_populates="location", cascade="all, delete-orphan", passive_deletes=True,
    )
    averaging_trials: Mapped[list[AveragingTrial]] = relationship(
        back_populates="location", cascade="all, delete-orphan", passive_deletes=True,
        order_by="AveragingTrial.n_frames",
    )


class Calibration(Base):
    """Intrinsics of one location's camera: from its images (Zhang) or imported from another tool."""

    __tablename__ = "calibration"

    id: Mapped[int] = mapped_column(primary_key=True)
    location_id: Mapped[int] = mapped_column(
        ForeignKey("camera_location.id", ondelete="CASCADE"), unique=True,
    )
    source: Mapped[CalibrationSource] = mapped_column(_enum(CalibrationSource))
    source_format: Mapped[str | None] = mapped_column(String(32), nullable=True)
    fx: Mapped[float] = mapped_column(Float)
    fy: Mapped[float] = mapped_column(Float)
    cx: Mapped[float] = mapped_column(Float)
    cy: Mapped[float] = mapped_column(Float)
    skew: Mapped[float] = mapped_column(Float, default=0.0)
    dist_model: Mapped[str] = mapped_column(String(32), doc="k1k2 | k1k2p1p2k3 | rational")
    dist: Mapped[list[Any]] = mapped_column(JSON, doc="OpenCV order k1 k2 p1 p2 [k3 [k4 k5 k6]]")
    image_width: Mapped[int] = mapped_column(Integer)
    image_height: Mapped[int] = mapped_column(Integer)
    rms_px: Mapped[float | None] = mapped_column(Float, nullable=True)
    std: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict, doc="1σ of every parameter")
    verdict: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    location: Mapped[CameraLocation] = relationship(back_populates="calibration")


class Image(Base):
    """An uploaded image file, stored once under data_dir by its SHA-256."""

    __tablename__ = "image"

    id: Mapped[int] = mapped_column(primary_key=True)
    sha256: Mapped[str] = mapped_column(String(64), unique=True)
    size_bytes: Mapped[int] = mapped_column(Integer)
    path: Mapped[str] = mapped_column(String(300), doc="relative to data_dir")
    media_type: Mapped[str] = mapped_column(String(64))
    width: Mapped[int] = mapped_column(Integer)
    height: Mapped[int] = mapped_column(Integer)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


class View(Base):
    """One robot stop seen from one location: the board pose and what it implies (camera frame, mm)."""

    __tablename__ = "view"
    __table_args__ = (UniqueConstraint("location_id", "stop_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    location_id: Mapped[int] = mapped_column(
        ForeignKey("camera_location.id", ondelete="CASCADE"), index=True,
    )
    image_id: Mapped[int | None] = mapped_column(
        ForeignKey("image.id", ondelete="RESTRICT"), nullable=True, index=True,
    )
    stop_id: Mapped[str] = mapped_column(String(128))
    detected: Mapped[bool] = mapped_column(Boolean, default=True)
    failure_reason: Mapped[str | None] = mapped_column(Text, nullable=True)
    excluded: Mapped[bool] = mapped_column(Boolean, default=False)
    # cam_from_board: X_cam = R(rvec)·X_board + tvec, tvec in mm.
    rvec: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    tvec_mm: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True)
    rms_px: Mapped[float | None] = mapped_column(Float, nullable=True)
    # N×2 float64 as bytes (`vantage.store.arrays`): read with one frombuffer, not parsed as JSON text.
    corners_px: Mapped[list[Any] | None] = mapped_column(PointArray, nullable=True, doc="N×2 detected, px")
    residuals_px: Mapped[list[Any] | None] = mapped_column(PointArray, nullable=True, doc="N×2 reproj − detected")
    corners_cam_mm: Mapped[list[Any] | None] = mapped_column(JSON, nullable=True, doc="p1..p4, 4×3")
    delta_y_mm: Mapped[float | None] = mapped_column(Float, nullable=True)

    location: Mapped[CameraLocation] = relationship(back_populates="views")
    image: Mapped[Image | None] = relationship()


class BurstFrame(Base):
    """Frame k of the burst taken at one stop from one location (for the averaging study)."""

    __tablename__ = "burst_frame"
    __table_args__ = (UniqueConstraint("location_id", "stop_id", "frame_index"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    location_id: Mapped[int] = mapped_column(
        ForeignKey("camera_location.id", ondelete="CASCADE"), index=True,
    )
    stop_id: Mapped[str] = mapped_column(String(128))
    frame_index: Mapped[int] = mapped_column(Integer)
    image_id: Mapped[int] = mapped_column(ForeignKey("image.id", ondelete="RESTRICT"), index=True)

    image: Mapped[Image] = relationship()


class TrackerReading(Base):
    """A laser-tracker measurement of the SMR at one robot stop (tracker frame, mm)."""

    __tablename__ = "tracker_reading"
    __table_args__ = (UniqueConstraint("session_id", "stop_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("session.id", ondelete="CASCADE"), index=True)
    stop_id: Mapped[str] = mapped_column(String(128))
    x_mm: Mapped[float] = mapped_column(Float)
    y_mm: Mapped[float] = mapped_column(Float)
    z_mm: Mapped[float] = mapped_column(Float)

    session: Mapped[Session] = relationship(back_populates="tracker_readings")


class RobotPose(Base):
    """The robot's flange pose at one stop: base_from_flange, X_base = R(rvec)·X_flange + t (mm, radians)."""

    __tablename__ = "robot_pose"
    __table_args__ = (UniqueConstraint("session_id", "stop_id"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    session_id: Mapped[int] = mapped_column(ForeignKey("session.id", ondelete="CASCADE"), index=True)
    stop_id: Mapped[str] = mapped_column(String(128))
    x_mm: Mapped[float] = mapped_column(Float)
    y_mm: Mapped[float] = mapped_column(Float)
    z_mm: Mapped[float] = mapped_column(Float)
    rvec: Mapped[list[Any]] = mapped_column(JSON, doc="rotation vector of base_from_flange, radians")

    session: Mapped[Session] = relationship(back_populates="robot_poses")


class HandEye(Base):
    """The hand-eye calibration of one location: base_from_cam, flange_from_board, errors and diagnostics.

    `result` is the whole result as `vantage.core.handeye.HandEyeResult.to_dict` gives it (4×4 matrices
    in mm, angles deg); the errors are also columns. A calibration that could not be made (too few stops
    with a robot pose, every solver failed) keeps `{"message": ...}` and null errors.
    """

    __tablename__ = "hand_eye"

    id: Mapped[int] = mapped_column(primary_key=True)
    location_id: Mapped[int] = mapped_column(ForeignKey("camera_location.id", ondelete="CASCADE"), unique=True)
    overall_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    rms_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    max_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    loo_overall_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    result: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)

    location: Mapped[CameraLocation] = relationship(back_populates="hand_eye")


class Registration(Base):
    """Best-fit rigid transform tracker_from_cam of one location and the detection errors it leaves.

    Rotation R = Rz(alpha)·Ry(beta)·Rx(gamma), radians; translation and errors in mm.
    """

    __tablename__ = "registration"
    __table_args__ = (UniqueConstraint("location_id", "n_frames"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    location_id: Mapped[int] = mapped_column(
        ForeignKey("camera_location.id", ondelete="CASCADE"), index=True,
    )
    n_frames: Mapped[int] = mapped_column(Integer, default=1, doc="averaging level the poses came from")
    method: Mapped[str] = mapped_column(String(16), doc="svd | simplex")
    alpha_rad: Mapped[float] = mapped_column(Float)
    beta_rad: Mapped[float] = mapped_column(Float)
    gamma_rad: Mapped[float] = mapped_column(Float)
    x_mm: Mapped[float] = mapped_column(Float)
    y_mm: Mapped[float] = mapped_column(Float)
    z_mm: Mapped[float] = mapped_column(Float)
    ex_mm: Mapped[float] = mapped_column(Float)
    ey_mm: Mapped[float] = mapped_column(Float)
    ez_mm: Mapped[float] = mapped_column(Float)
    overall_mm: Mapped[float] = mapped_column(Float)
    rms_mm: Mapped[float] = mapped_column(Float)
    max_mm: Mapped[float] = mapped_column(Float)
    loo_overall_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    degenerate: Mapped[bool] = mapped_column(Boolean, default=False)
    singular_values: Mapped[list[Any]] = mapped_column(JSON, default=list)
    per_stop: Mapped[list[Any]] = mapped_column(JSON, default=list)

    location: Mapped[CameraLocation] = relationship(back_populates="registrations")


class AveragingTrial(Base):
    """One averaging level N of the burst study at one location."""

    __tablename__ = "averaging_trial"
    __table_args__ = (UniqueConstraint("location_id", "n_frames"),)

    id: Mapped[int] = mapped_column(primary_key=True)
    location_id: Mapped[int] = mapped_column(
        ForeignKey("camera_location.id", ondelete="CASCADE"), index=True,
    )
    n_frames: Mapped[int] = mapped_column(Integer)
    ex_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    ey_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    ez_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    overall_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    corner_scatter_px: Mapped[float | None] = mapped_column(Float, nullable=True)
    pose_scatter_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    rms_px: Mapped[float | None] = mapped_column(Float, nullable=True)
    criterion: Mapped[str] = mapped_column(Text, default="")
    is_best: Mapped[bool] = mapped_column(Boolean, default=False)

    location: Mapped[CameraLocation] = relationship(back_populates="averaging_trials")


#: The unique partial index on job.session_id over queued and running jobs (migration f3a91c0d7b52).
ACTIVE_JOB_INDEX = "uq_job_active_session"


class Job(Base):
    """Long work run outside a request (import + analysis), with progress the UI polls."""

    __tablename__ = "job"
    # One queued or running job per session, kept by the database: two requests starting a job on one session
    # in the same instant cannot both pass the active-job check (the second insert fails; the API says 409).
    __table_args__ = (Index(ACTIVE_JOB_INDEX, "session_id", unique=True,
                            sqlite_where=text("status IN ('queued', 'running')"),
                            postgresql_where=text("status IN ('queued', 'running')")),)

    id: Mapped[str] = mapped_column(String(32), primary_key=True, default=new_job_id)
    kind: Mapped[str] = mapped_column(String(64))
    session_id: Mapped[int | None] = mapped_column(
        ForeignKey("session.id", ondelete="SET NULL"), nullable=True, index=True,
    )
    status: Mapped[JobStatus] = mapped_column(_enum(JobStatus), default=JobStatus.QUEUED, index=True)
    progress: Mapped[float] = mapped_column(Float, default=0.0, doc="0..1")
    step: Mapped[str] = mapped_column(Text, default="")
    error: Mapped[str | None] = mapped_column(Text, nullable=True)
    params: Mapped[dict[str, Any]] = mapped_column(JSON, default=dict)
    # An import's or extension's plan (vantage.services.import_plan.ImportPlan.to_json), written with the job in
    # the request that checked the upload; deferred: the progress polls never load it.
    plan: Mapped[dict[str, Any] | None] = mapped_column(JSON, nullable=True, deferred=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    finished_at: Mapped[datetime | None] = mapped_column(UTCDateTime(), nullable=True)
    worker: Mapped[str | None] = mapped_column(
        String(300), nullable=True, doc="host:pid of the process that ran (or runs) it",
    )


class DataStore(Base):
    """The identity of the data folder (`VANTAGE_DATA_DIR`) that holds this database's images.

    One row, written with the same id into `<data_dir>/store-id` by the server; a `vantage worker` on
    another machine compares the two before taking jobs (README "Running on several machines").
    """

    __tablename__ = "data_store"

    store_id: Mapped[str] = mapped_column(String(32), primary_key=True)
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)


# --- camera_location's copy of its session's board -------------------------------------------------------------


def _board_of(connection: Connection, location: CameraLocation) -> tuple[int, int, float]:
    """(cols, rows, square_mm) of the board of `location`'s session: from the objects in memory when the
    session and its board are loaded (a new import), else read through the flush's connection."""
    session = attributes.instance_state(location).attrs.session.loaded_value
    if isinstance(session, Session):
        board = attributes.instance_state(session).attrs.board_spec.loaded_value
        if isinstance(board, BoardSpec):
            return board.cols, board.rows, board.square_mm
        session_id = session.id
    else:
        session_id = location.session_id
    row = connection.execute(select(BoardSpec.cols, BoardSpec.rows, BoardSpec.square_mm)
                             .join(Session, Session.board_spec_id == BoardSpec.id)
                             .where(Session.id == session_id)).one()
    return row[0], row[1], row[2]


@event.listens_for(CameraLocation, "before_insert")
@event.listens_for(CameraLocation, "before_update")
def _copy_board(_mapper: Any, connection: Connection, location: CameraLocation) -> None:
    if location.board_cols is None or attributes.instance_state(location).attrs.session_id.history.has_changes():
        location.board_cols, location.board_rows, location.board_square_mm = _board_of(connection, location)


@event.listens_for(BoardSpec, "after_update")
def _board_changed(_mapper: Any, connection: Connection, board: BoardSpec) -> None:
    """A board row edited in place: the copies of every location of its sessions follow."""
    sessions = select(Session.id).where(Session.board_spec_id == board.id)
    connection.execute(update(CameraLocation).where(CameraLocation.session_id.in_(sessions))
                       .values(board_cols=board.cols, board_rows=board.rows, board_square_mm=board.square_mm))


@event.listens_for(Session, "after_update")
def _session_board_changed(_mapper: Any, connection: Connection, session: Session) -> None:
    """A session given another board row: its locations' copies follow."""
    if attributes.instance_state(session).attrs.board_spec_id.history.has_changes():
        connection.execute(update(CameraLocation).where(CameraLocation.session_id == session.id).values(
            board_cols=select(BoardSpec.cols).where(BoardSpec.id == session.board_spec_id).scalar_subquery(),
            board_rows=select(BoardSpec.rows).where(BoardSpec.id == session.board_spec_id).scalar_subquery(),
            board_square_mm=select(BoardSpec.square_mm).where(BoardSpec.id == session.board_spec_id)
            .scalar_subquery()))
