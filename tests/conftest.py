"""Shared fixtures: a migrated database in a temporary data dir, an app client, real data paths."""

from __future__ import annotations

import os

# One BLAS thread per test process, set before numpy is first imported (here: plugins do not import it). The
# suite's matrices are small; a second OpenBLAS thread only spins, and on a loaded machine it spins against the
# other processes: on 30 quick hand-eye and uncertainty tests, 25 CPU-s with one thread against more than twice
# that with two (docs/development.md). The detection workers inherit it; the caller's setting wins.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import copy
import multiprocessing
import resource
import shutil
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import create_engine, text
from sqlalchemy.engine import make_url
from sqlalchemy.orm import Session, sessionmaker

from tests.edit_loop_support import move_out_of_the_edit_loop
from vantage.api.app import create_app
from vantage.services import detection_pool
from vantage.settings import Settings
from vantage.store import migrate
from vantage.store.db import make_engine, make_session_factory

REPO_ROOT = Path(__file__).resolve().parents[1]
#: `../shared/` beside the checkout holds real data; tests that need it skip when it is absent.
SHARED_DIR = Path(os.environ.get("VANTAGE_SHARED_DIR", REPO_ROOT.parent / "shared"))
ARTIFACTS_DIR = REPO_ROOT / "tests" / "artifacts"


#: Small real data sets carried by the repository (each folder has its PROVENANCE.md, SHA256SUMS and licence note).
TEST_DATA_DIR = REPO_ROOT / "tests" / "data"


def in_repo_path(*parts: str) -> Path | None:
    """The in-repo copy of a ../shared path, or None: `("datasets", name, ...)` lives at tests/data/name/...."""
    rest = parts[1:] if parts[:1] == ("datasets",) else parts
    if not rest:
        return None
    path = TEST_DATA_DIR.joinpath(*rest)
    return path if path.exists() else None


def shared_path(*parts: str) -> Path:
    """A real-data path: the in-repo copy under tests/data when there is one, else under ../shared.

    Only the larger sets stay in ../shared; when one is absent the test skips naming the set and the path.
    """
    local = in_repo_path(*parts)
    if local is not None:
        return local
    path = SHARED_DIR.joinpath(*parts)
    if not path.exists():
        name = "/".join(parts[:2])
        pytest.skip(f"real data set {name!r} not available: {path} is absent "
                    "(only the small sets are carried in tests/data)")
    return path


#: A PostgreSQL *server* URL (any database the role can connect to, e.g. .../postgres). When set, every test
#: that uses the database gets a fresh database of its own on that server, dropped afterwards.
TEST_DATABASE_URL = os.environ.get("VANTAGE_TEST_DATABASE_URL") or None
#: Fixtures that put a test on the database; such tests get the `db` marker (`pytest -m db` selects them).
DB_FIXTURES = {"settings", "migrated", "db_factory", "client", "database_url", "imported_session"}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if DB_FIXTURES & set(getattr(item, "fixturenames", ())):
            item.add_marker(pytest.mark.db)
    move_out_of_the_edit_loop(items)  # after the db markers: a database test moved out keeps its PostgreSQL run


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption("--cpu-durations", type=int, default=None, metavar="N",
                     help="list the N tests and the N test files that used the most CPU time (this process, its "
                          "threads and its finished child processes; setup and teardown included). Unlike "
                          "--durations, it hardly depends on what else the machine runs.")


#: CPU seconds of each test (node id), filled when --cpu-durations is given. Summed over the items that share a
#: node id (schemathesis runs every operation of the fuzz test under the test's one id), so none is lost.
_CPU_S: dict[str, float] = {}
#: How many test items `_CPU_S` counts (more than its keys when items share a node id).
_CPU_ITEMS = 0


def _cpu_s() -> float:
    """CPU seconds (user + system) of this process, of its children that have been waited for, and of its
    live multiprocessing children (the detection workers, kept for the whole run by `_detection_workers`)."""
    live = 0.0
    for child in multiprocessing.active_children():  # reaps the finished ones first: RUSAGE_CHILDREN has them
        try:  # utime and stime, fields 14 and 15 of /proc/PID/stat, counted after the ")" closing the name
            fields = Path(f"/proc/{child.pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        live += (int(fields[11]) + int(fields[12])) / _CLOCK_TICKS
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime + live


_CLOCK_TICKS = os.sysconf("SC_CLK_TCK")


@pytest.fixture(scope="session", autouse=True)
def _detection_workers() -> Iterator[None]:
    """One set of detection workers for the whole run: the run holds the pools (`detection_pool.hold`), so an
    app's shutdown or a CLI import leaves them running for the next test instead of spawning new ones (each
    worker ≈ 1 CPU-s to start: numpy, OpenCV and vantage imported again)."""
    detection_pool.hold()
    try:
        yield
    finally:
        detection_pool.release()


@pytest.fixture(scope="session", autouse=True)
def _shared_sqlite_statements() -> Iterator[None]:
    """On SQLite, every engine the product makes in this run (`vantage.store.db.make_engine`: one per app, CLI
    command and test) shares one dialect and one cache of compiled statements, as the engines of one server
    process would if it had a single engine: each test's new engine otherwise compiles every query again (the
    lifespan's `recover()` alone ≈ 11 ms of its 26 ms an app). Same SQL, same pragmas and pool per engine; only
    the compiling is shared. Not on PostgreSQL (its dialect holds what the server it connected to said)."""
    if TEST_DATABASE_URL is not None:
        yield
        return
    from sqlalchemy.util import LRUCache

    from vantage.store import db

    original = db.create_engine
    shared: dict[str, Any] = {}
    compiled: LRUCache[Any, Any] = LRUCache(5000)  # an engine's own holds 500; the suite's statements, all

    def create_engine_sharing(url: Any, **kwargs: Any) -> Any:
        engine = original(url, **kwargs)
        if engine.dialect.name == "sqlite":
            # SQLAlchemy keys its compiled cache by the dialect object: one dialect for all, one cache for all.
            engine.dialect = engine.pool._dialect = shared.setdefault("dialect", engine.dialect)
            engine._compiled_cache = compiled
        return engine

    db.create_engine = create_engine_sharing  # type: ignore[assignment]
    try:
        yield
    finally:
        db.create_engine = original


@pytest.hookimpl(wrapper=True)
def pytest_runtest_protocol(item: pytest.Item, nextitem: pytest.Item | None) -> Iterator[None]:
    global _CPU_ITEMS
    if item.config.getoption("--cpu-durations") is None:
        return (yield)
    start = _cpu_s()  # a session fixture's first build is charged to the test that asked for it first
    try:
        return (yield)
    finally:
        _CPU_S[item.nodeid] = _CPU_S.get(item.nodeid, 0.0) + _cpu_s() - start
        _CPU_ITEMS += 1


def pytest_terminal_summary(terminalreporter: Any, config: pytest.Config) -> None:
    n = config.getoption("--cpu-durations")
    if n is None or not _CPU_S:
        return
    by_file: dict[str, float] = {}
    for nodeid, seconds in _CPU_S.items():
        by_file[nodeid.split("::")[0]] = by_file.get(nodeid.split("::")[0], 0.0) + seconds
    total = sum(_CPU_S.values())
    terminalreporter.write_sep("=", f"most CPU time: {total:.1f} s in {_CPU_ITEMS} tests, {_cpu_s():.1f} s in "
                                    "the whole run (start-up, imports and collection included)")
    for nodeid, seconds in sorted(_CPU_S.items(), key=lambda kv: -kv[1])[:n]:
        terminalreporter.write_line(f"{seconds:8.2f}s  {nodeid}")
    terminalreporter.write_sep("-", "by test file")
    for path, seconds in sorted(by_file.items(), key=lambda kv: -kv[1])[:n]:
        terminalreporter.write_line(f"{seconds:8.2f}s  {path}")


@pytest.fixture
def database_url(tmp_path: Path) -> Iterator[str | None]:
    """None (SQLite in the data dir), or the URL of a new, empty PostgreSQL database for this test only."""
    if TEST_DATABASE_URL is None:
        yield None
        return
    server = make_url(TEST_DATABASE_URL)
    name = f"vantage_test_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        yield server.set(database=name).render_as_string(hide_password=False)
        with admin.connect() as conn:
            # FORCE ends connections a test left open (PostgreSQL 13+).
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


@pytest.fixture
def settings(tmp_path: Path, database_url: str | None) -> Settings:
    """Settings pointing at a fresh data dir and a fresh database (see `database_url`)."""
    return Settings(data_dir=tmp_path / "data", database_url=database_url)


@pytest.fixture(scope="session")
def migrated_template(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A database migrated to the head once per test run, which `migrated` copies for each test: a file on
    SQLite, a template database on PostgreSQL. Running the migrations for every test cost about 0.2 CPU-s each."""
    if TEST_DATABASE_URL is None:
        template = Settings(data_dir=tmp_path_factory.mktemp("migrated-template"), database_url=None)
        migrate.upgrade(template.resolved_database_url)
        yield str(template.data_dir / "vantage.sqlite3")
        return
    server = make_url(TEST_DATABASE_URL)
    name = f"vantage_template_{uuid.uuid4().hex[:12]}"
    admin = create_engine(server, isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{name}"'))
        migrate.upgrade(server.set(database=name).render_as_string(hide_password=False))
        yield name
        with admin.connect() as conn:
            conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


@pytest.fixture
def migrated(settings: Settings, migrated_template: str, request: pytest.FixtureRequest) -> Settings:
    """`settings` with its database at the migrations' head (a copy of `migrated_template`); for a test that
    uses `imported_session` or a `seeded_database` fixture, a copy of that template instead (database and data
    dir)."""
    settings.ensure_data_dir()
    template: str | ImportedTemplate | SeededTemplate = migrated_template
    sources = [name for name in request.fixturenames if name in _SEEDS or name == "imported_session"]
    if len(sources) > 1:
        raise pytest.UsageError(f"{request.node.nodeid}: a test's database starts from one template, not from "
                                f"each of {', '.join(sources)}")
    if sources == ["imported_session"]:
        template = request.getfixturevalue("imported_templates")(**request.getfixturevalue("imported_spec"))
    elif sources:
        template = request.getfixturevalue("seeded_templates")(sources[0])
    if not isinstance(template, str):
        shutil.copytree(template.data_dir, settings.data_dir, dirs_exist_ok=True)
    if TEST_DATABASE_URL is None:
        if isinstance(template, str):
            shutil.copyfile(template, settings.data_dir / "vantage.sqlite3")
        return settings
    _recreate_from(settings, template if isinstance(template, str) else template.database)
    return settings


def _recreate_from(settings: Settings, template_db: str) -> None:
    """Re-make the (empty) PostgreSQL database of `settings` as a copy of the database `template_db`."""
    url = make_url(settings.resolved_database_url)
    admin = create_engine(make_url(TEST_DATABASE_URL or ""), isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:  # the empty database `database_url` made, re-made from the template
            conn.execute(text(f'DROP DATABASE "{url.database}" WITH (FORCE)'))
            conn.execute(text(f'CREATE DATABASE "{url.database}" TEMPLATE "{template_db}"'))
    finally:
        admin.dispose()


#: The seeds `seeded_database` made fixtures of, by the fixture's name (unique in the suite).
_SEEDS: dict[str, Callable[[sessionmaker[Session], Path], Any]] = {}


def seeded_database(seed: Callable[[sessionmaker[Session], Path], Any]) -> Any:
    """Make `seed(factory, data_dir) -> value` a fixture of the same name: a test that asks for it starts from a
    database and data dir that `seed` filled once per test run (on a copy of `migrated_template`), copied for
    the test like `migrated_template` is, and gets a copy of `value`. For seeds of many rows that tests only read
    or change in their own copy: inserting them again for each test cost up to 0.3 CPU-s."""
    name = seed.__name__
    if _SEEDS.setdefault(name, seed) is not seed:
        raise pytest.UsageError(f"two seeded databases are named {name!r} ({seed.__module__} and "
                                f"{_SEEDS[name].__module__}): fixture names of seeds must be unique")

    @pytest.fixture(name=name)
    def fixture(migrated: Settings, seeded_templates: Callable[[str], SeededTemplate]) -> Any:
        return copy.deepcopy(seeded_templates(name).value)

    fixture.__doc__ = seed.__doc__
    return fixture


@dataclass(frozen=True)
class SeededTemplate:
    """A database a seed filled once per test run: its data dir (the SQLite file too) and, on PostgreSQL, its
    template database; `value` is what the seed returned."""

    data_dir: Path
    database: str
    value: Any


@pytest.fixture(scope="session")
def seeded_templates(tmp_path_factory: pytest.TempPathFactory,
                     migrated_template: str) -> Iterator[Callable[[str], SeededTemplate]]:
    """`seeded_templates(name) -> SeededTemplate`: the seed registered as `name`, run once per test run."""
    built: dict[str, SeededTemplate] = {}

    def build(name: str) -> SeededTemplate:
        if name not in built:
            data_dir = tmp_path_factory.mktemp(f"seeded-{name}") / "data"
            database = _template_copy(migrated_template, data_dir)
            settings = Settings(data_dir=data_dir, database_url=_url_of(database))
            engine = make_engine(settings.resolved_database_url)
            try:
                value = _SEEDS[name](make_session_factory(engine), data_dir)
            finally:
                engine.dispose()  # no connection left on a template
            built[name] = SeededTemplate(data_dir, database, value)
        return built[name]

    yield build
    _drop_databases([t.database for t in built.values()])


def _template_copy(migrated_template: str, data_dir: Path) -> str:
    """A new database at the migrations' head for a template: the SQLite file in `data_dir`, or the name of a new
    PostgreSQL database made from `migrated_template`."""
    data_dir.mkdir(parents=True, exist_ok=True)
    if TEST_DATABASE_URL is None:
        shutil.copyfile(migrated_template, data_dir / "vantage.sqlite3")
        return str(data_dir / "vantage.sqlite3")
    database = f"vantage_seeded_{uuid.uuid4().hex[:12]}"
    admin = create_engine(make_url(TEST_DATABASE_URL), isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            conn.execute(text(f'CREATE DATABASE "{database}" TEMPLATE "{migrated_template}"'))
    finally:
        admin.dispose()
    return database


def _url_of(database: str) -> str | None:
    """The URL of a template database `_template_copy` made: None on SQLite (the data dir's file)."""
    if TEST_DATABASE_URL is None:
        return None
    return make_url(TEST_DATABASE_URL).set(database=database).render_as_string(hide_password=False)


def _drop_databases(names: list[str]) -> None:
    """Drop the PostgreSQL template databases `names` (nothing on SQLite: the files go with the temporary dirs)."""
    if TEST_DATABASE_URL is None or not names:
        return
    admin = create_engine(make_url(TEST_DATABASE_URL), isolation_level="AUTOCOMMIT")
    try:
        with admin.connect() as conn:
            for name in names:
                conn.execute(text(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)'))
    finally:
        admin.dispose()


@dataclass(frozen=True)
class ImportedTemplate:
    """A simulated session imported once per test run through the API (upload, job, report), kept as a
    template: its data dir (image store; the SQLite file too) and, on PostgreSQL, a template database."""

    data_dir: Path
    database: str  # the SQLite file in `data_dir`, or the PostgreSQL template database's name
    folder: Path  # the simulated session's folder (session.json, images, truth)
    zip_path: Path
    session_id: int
    job: dict[str, Any]  # the import job's JSON as `GET job_url` answered when it was done


@pytest.fixture(scope="session")
def imported_templates(tmp_path_factory: pytest.TempPathFactory, migrated_template: str,
                       simulated: Callable[..., tuple[Path, Path]]) -> Iterator[Callable[..., ImportedTemplate]]:
    """`imported_templates(**simulated kwargs) -> ImportedTemplate`: each simulated session imported once per
    test run, the way a test would (`POST /api/v1/sessions/import` on a fresh migrated database, the job run to
    the end). An import costs seconds of CPU; a copy of its result, milliseconds."""
    from tests.sessions_support import wait_for_job

    built: dict[Path, ImportedTemplate] = {}  # by the simulated folder: the same session for the same arguments
    databases: list[str] = []

    def build(**kwargs: Any) -> ImportedTemplate:
        folder, zip_path = simulated(**kwargs)
        if folder in built:
            return built[folder]
        data_dir = tmp_path_factory.mktemp("imported-template") / "data"
        database = _template_copy(migrated_template, data_dir)
        if TEST_DATABASE_URL is not None:
            databases.append(database)
        settings = Settings(data_dir=data_dir, database_url=_url_of(database))
        settings.ensure_data_dir()
        # the app's lifespan disposes of its engine: no connection is left on the template afterwards
        with TestClient(create_app(settings), headers=dict(SCRIPT_HEADERS)) as client:
            r = client.post("/api/v1/sessions/import",
                            files={"archive": (zip_path.name, zip_path.read_bytes(), "application/zip")})
            assert r.status_code == 202, r.text
            job = wait_for_job(client, r.json()["job_url"])
            assert job["status"] == "done", job
        built[folder] = ImportedTemplate(data_dir, database, folder, zip_path, r.json()["session_id"], job)
        return built[folder]

    yield build
    _drop_databases(databases)


@pytest.fixture
def imported_spec() -> dict[str, Any]:
    """The `simulated(...)` arguments of the session `imported_session` starts from (the default session: 3
    locations × 6 stops, pick-and-place path); override this fixture in a module to start from another."""
    return {}


@pytest.fixture
def imported_session(migrated: Settings, imported_templates: Callable[..., ImportedTemplate],
                     imported_spec: dict[str, Any]) -> ImportedTemplate:
    """The simulated session of `imported_spec`, already imported through the API into this test's database and
    data dir (`migrated` starts from a copy of its template, so `client` and `db_factory` see it): the same
    rows, files and job as the test's own upload would have made, without re-running the import."""
    return imported_templates(**imported_spec)


@pytest.fixture
def db_factory(migrated: Settings) -> Iterator[sessionmaker[Session]]:
    engine = make_engine(migrated.resolved_database_url)
    yield make_session_factory(engine)
    engine.dispose()


#: What a script sends with every request to a server without a token (README "Access and security"): a
#: state-changing request needs it (or a same-origin Origin), so no other site's page can make one.
SCRIPT_HEADERS = {"X-Requested-With": "vantage"}  # pass a copy: TestClient adds its user-agent to the dict


@pytest.fixture
def client(migrated: Settings) -> Iterator[TestClient]:
    with TestClient(create_app(migrated), headers=dict(SCRIPT_HEADERS)) as c:
        yield c


@pytest.fixture(scope="session")
def simulated(tmp_path_factory: pytest.TempPathFactory):
    """`simulated(**kwargs) -> (folder, zip)`: simulated sessions, each rendered once per test run."""
    from tests.sessions_support import make_simulated_session

    root = tmp_path_factory.mktemp("simulated")
    return lambda **kwargs: make_simulated_session(root, **kwargs)
