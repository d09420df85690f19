"""Run one import (start_import + run_import) in this process and print its peak RSS as JSON.

    python -m bench.import_child ZIP DATA_DIR WORKERS

Peak RSS: `ru_maxrss` of this process (RUSAGE_SELF) and of its detection workers (RUSAGE_CHILDREN, the
largest one), KiB → MiB. The parent also polls /proc for the sum over the process tree.
"""

from __future__ import annotations

import json
import resource
import shutil
import sys
import time
from pathlib import Path


def main() -> None:
    zip_src, data, workers = Path(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
    from vantage.services import detection_pool, importer
    from vantage.settings import Settings
    from vantage.store import migrate
    from vantage.store.db import make_engine, make_session_factory

    settings = Settings(data_dir=data, workers=workers)
    settings.ensure_data_dir()
    migrate.upgrade(settings.resolved_database_url)
    engine = make_engine(settings.resolved_database_url)
    factory = make_session_factory(engine)
    upload = importer.new_upload_path(settings)
    shutil.copyfile(zip_src, upload)
    t0 = time.perf_counter()
    with factory() as db, db.begin():
        ticket = importer.start_import(db, settings, upload)
    importer.run_import(factory, settings, ticket, lambda *a, **k: None)
    seconds = time.perf_counter() - t0
    detection_pool.shutdown_pools()
    engine.dispose()
    own = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    kids = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    print(json.dumps({"self_mib": own, "worker_mib": kids, "seconds": seconds, "session_id": ticket.session_id}))


if __name__ == "__main__":
    main()
