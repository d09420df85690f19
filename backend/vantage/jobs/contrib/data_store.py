"""The data folder's identity on the task queue: the server names its `VANTAGE_DATA_DIR` as the database's
store (`claim_store`: a `data_store` row and `<data_dir>/store-id`), and a `vantage worker` checks at start-up
that its folder is that one (`check_worker_store`), so a worker on another machine never writes images where
the server cannot read them. PostgreSQL only (`vantage.jobs.contrib.procrastinate`)."""

from __future__ import annotations

import tempfile
import uuid
from pathlib import Path

from sqlalchemy import inspect, select, text
from sqlalchemy.orm import Session, sessionmaker

from vantage.errors import ConfigurationError
from vantage.settings import Settings
from vantage.store.models import DataStore, Image

#: Marker file in the data folder; its content equals the database's `data_store` row.
STORE_ID_FILE = "store-id"


def _marker(data_dir: Path) -> str | None:
    path = data_dir / STORE_ID_FILE
    return path.read_text().strip() if path.is_file() else None


def claim_store(factory: sessionmaker[Session], data_dir: Path) -> str:
    """The server's side: name its data folder as this database's store (`data_store` row and
    `<data_dir>/store-id`), or check that it is. Raises ConfigurationError when the folder belongs to
    another database, or when the database names images and the folder has no marker."""
    on_disk = _marker(data_dir)
    with factory() as db, db.begin():
        db.execute(text("LOCK TABLE data_store IN EXCLUSIVE MODE"))  # two servers starting at once
        row = db.scalars(select(DataStore)).first()
        if row is None:
            store_id = on_disk or uuid.uuid4().hex
            db.add(DataStore(store_id=store_id))
        else:
            store_id = row.store_id
            if on_disk is None and db.scalars(select(Image.id).limit(1)).first() is not None:
                raise ConfigurationError(
                    f"VANTAGE_DATA_DIR {data_dir} has no {STORE_ID_FILE}, but this database's images are in the "
                    f"data folder {store_id}: point VANTAGE_DATA_DIR at that folder")
    if on_disk is None:
        tmp = data_dir / f".{STORE_ID_FILE}.{uuid.uuid4().hex}"
        tmp.write_text(store_id + "\n")
        tmp.replace(data_dir / STORE_ID_FILE)
    elif on_disk != store_id:
        raise ConfigurationError(
            f"VANTAGE_DATA_DIR {data_dir} belongs to another database (its {STORE_ID_FILE} is {on_disk}; this "
            f"database's data folder is {store_id})")
    return store_id


def check_worker_store(settings: Settings, factory: sessionmaker[Session]) -> str:
    """A worker's start-up check: the data folder exists, this user can write to it, and it is the one
    the server of this database uses (same `store-id`). Raises ConfigurationError saying what is wrong."""
    data_dir = settings.data_dir
    shared = "all machines must mount the same shared folder there (README \"Running on several machines\")"
    if not data_dir.is_dir():
        raise ConfigurationError(f"VANTAGE_DATA_DIR {data_dir} does not exist: {shared}")
    try:
        for sub in ("staging", "images"):
            (data_dir / sub).mkdir(exist_ok=True)
            with tempfile.NamedTemporaryFile(dir=data_dir / sub, prefix=".write-test-"):
                pass
    except OSError as exc:
        raise ConfigurationError(f"VANTAGE_DATA_DIR {data_dir} is not writable by this worker "
                                 f"({exc.strerror}: {exc.filename}); it writes uploads' staging and images there"
                                 ) from None
    with factory() as db:
        if not inspect(db.connection()).has_table("procrastinate_jobs"):
            raise ConfigurationError("the database has no task queue: run `vantage db upgrade`")
        row = db.scalars(select(DataStore)).first()
    if row is None:
        raise ConfigurationError("no server has named a data folder for this database yet: start "
                                 "`vantage serve` with VANTAGE_QUEUE=procrastinate once, then the workers")
    on_disk = _marker(data_dir)
    if on_disk != row.store_id:
        found = f"its {STORE_ID_FILE} is {on_disk}" if on_disk else f"it has no {STORE_ID_FILE}"
        raise ConfigurationError(f"VANTAGE_DATA_DIR {data_dir} is not the data folder of this database's server "
                                 f"({found}, the server's is {row.store_id}): {shared}")
    return row.store_id
