"""SQLAlchemy 2 models for the whole Vantage domain (see README "Conventions"): a session, its camera locations
and the rows of their analysis here; the declarative base, column types and enumerations in
`vantage.store.model_base`, the board, camera and image rows in `vantage.store.reference_models`, the job and
data-folder rows in `vantage.store.job_models`. Every model is importable from this module, and importing it
registers them all on `Base.metadata` (Alembic's `env.py` reads that).

Units: every length is millimetres, every angle radians, pixel coordinates follow OpenCV (origin at the
centre of the top-left pixel). Small arrays (rvec, corners, distortion) are JSON lists so the schema is
the same on SQLite and PostgreSQL. Derived results that the placements query filters on (ΔY, errors)
are denormalised onto `CameraLocation` so the query stays one indexed table scan.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import (
    JSON,
    Boolean,
    Connection,
    Float,
    ForeignKey,
    Index,
    Integer,
    String,
    Text,
    UniqueConstraint,
    event,
    select,
    update,
)
from sqlalchemy.orm import Mapped, attributes, mapped_column, relationship

from vantage.store.arrays import PointArray
from vantage.store.job_models import ACTIVE_JOB_INDEX, DataStore, Job, new_job_id
from vantage.store.model_base import (
    NAMING_CONVENTION,
    Base,
    CalibrationSource,
    EdgePairing,
    JobStatus,
    SessionStatus,
    UTCDateTime,
    string_enum,
    utcnow,
)
from vantage.store.reference_models import BoardSpec, Camera, Image

__all__ = [
    "ACTIVE_JOB_INDEX", "NAMING_CONVENTION", "AveragingTrial", "Base", "BoardSpec", "BurstFrame", "Calibration",
    "CalibrationSource", "Camera", "CameraLocation", "DataStore", "EdgePairing", "HandEye", "Image", "Job",
    "JobStatus", "Registration", "RobotPose", "Session", "SessionStatus", "TrackerReading", "UTCDateTime", "View",
    "new_job_id", "utcnow",
]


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
        string_enum(SessionStatus), default=SessionStatus.READY, server_default=SessionStatus.READY.value, index=True,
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
    # session.json's tracker.sigma_mm: σ per axis of a tracker reading, mm; None: not declared (assumed)
    tracker_sigma_mm: Mapped[float | None] = mapped_column(Float, nullable=True)
    # The robot of robot.csv (session.json "robot"): its name and the rotation convention its file used.
    robot_name: Mapped[str | None] = mapped_column(String(200), nullable=True)
    robot_rotation: Mapped[str | None] = mapped_column(String(32), nullable=True)
    # eye_to_hand (the camera stands still) or eye_in_hand (it rides on the flange); None: eye_to_hand
    robot_mount: Mapped[str | None] = mapped_column(String(16), nullable=True)
    # session.json's robot.repeatability: {"translation_mm", "rotation_deg"}, σ per axis; None: not declared
    robot_repeatability: Mapped[dict[str, float] | None] = mapped_column(JSON, nullable=True)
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
    source: Mapped[CalibrationSource] = mapped_column(string_enum(CalibrationSource))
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
    own_solve_digest: Mapped[str | None] = mapped_column(
        String(64), nullable=True, doc="sha256 of the inputs of the location's own solve (services.solve_digest): "
        "a re-solve reuses the stored own solve (uncertainty.own_intrinsics) while it matches; None: recompute")
    created_at: Mapped[datetime] = mapped_column(UTCDateTime(), default=utcnow)

    location: Mapped[CameraLocation] = relationship(back_populates="calibration")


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
