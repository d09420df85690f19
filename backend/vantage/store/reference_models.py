"""The rows a session refers to and that outlive none of its analysis: its board (`BoardSpec`), its camera
(`Camera`) and the image files (`Image`, stored once by SHA-256 under the data folder). Units as in
`vantage.store.models`: millimetres, pixels.
"""

from __future__ import annotations

from datetime import datetime
from typing import Any

from sqlalchemy import JSON, Boolean, Float, Index, Integer, String
from sqlalchemy.orm import Mapped, mapped_column

from vantage.store.model_base import Base, EdgePairing, UTCDateTime, string_enum, utcnow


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
    pairing: Mapped[EdgePairing] = mapped_column(string_enum(EdgePairing), default=EdgePairing.X_EDGES)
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
