"""The participant API's statements: compiled once per database, run on the driver's cursor.

SQLAlchemy's Core execution of a cached statement costs about 30 µs of Python per
statement: an execution context, the compiled cache's lookup, the parameters' processing,
a result object and the engine's events. A participant request's statements are a few
fixed ones (its participant by token, the claim of its row, an insert or two, an update)
that the database itself runs in a few µs, so that overhead was the largest share of the
server's CPU per participant.

A :class:`Prepared` statement is an ordinary Core statement, compiled by SQLAlchemy's own
compiler once per dialect (and, for an INSERT, once per set of columns given). It runs on
the DBAPI cursor of the request's :class:`~sqlalchemy.engine.Connection`, inside that
connection's transaction, with each column type's own bind and result processors, so it
writes and reads exactly what ``Connection.execute`` would. Transactions stay
SQLAlchemy's: begin, commit and rollback go through the Connection. Where the driver
opens a transaction implicitly with a connection's first statement (psycopg), the
Connection is begun first, as its own execute would (SQLAlchemy's autobegin), so that
its commit, and the pool's reset, end that transaction; the app's SQLite connections run
without the driver's implicit transactions (app.db), and there a statement outside BEGIN
is its own transaction.

Only what these statements need is supported; anything else (an ``IN`` list expanded at
execution, escaped parameter names, a server-side default it would have to fetch) is
refused when the statement is compiled, not worked around.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from typing import Any

from sqlalchemy import Connection, Insert, Table
from sqlalchemy.engine import Dialect
from sqlalchemy.sql.compiler import SQLCompiler
from sqlalchemy.sql.elements import ClauseElement

Processor = Callable[[Any], Any] | None


@dataclass(frozen=True)
class _Compiled:
    sql: str
    # The parameters in the order the SQL takes them (positional dialects) or by name.
    names: tuple[str, ...]
    positional: bool
    processors: tuple[Processor, ...]
    # Values of parameters that are not given: bound literals and column defaults.
    defaults: Mapping[str, Callable[[], Any]]
    results: tuple[Processor, ...]
    # Whether the driver opens a transaction implicitly (see the module's text).
    autobegin: bool

    def parameters(self, given: Mapping[str, Any]) -> Sequence[Any] | dict[str, Any]:
        values = []
        for name, process in zip(self.names, self.processors, strict=True):
            value = given[name] if name in given else self.defaults[name]()
            values.append(value if process is None or value is None else process(value))
        if self.positional:
            return values
        return dict(zip(self.names, values, strict=True))

    def row(self, raw: Sequence[Any]) -> tuple[Any, ...]:
        return tuple(
            value if process is None or value is None else process(value)
            for value, process in zip(raw, self.results, strict=True)
        )


class Prepared:
    """A Core statement run on the driver (see the module's text). Build it once, at
    import, like the statement it wraps."""

    def __init__(self, statement: ClauseElement) -> None:
        self.statement = statement
        self._compiled: dict[tuple[Dialect, tuple[str, ...] | None], _Compiled] = {}

    def compiled(self, dialect: Dialect, keys: tuple[str, ...] | None = None) -> _Compiled:
        key = (dialect, keys)
        found = self._compiled.get(key)
        if found is None:
            found = self._compiled[key] = _compile(self.statement, dialect, keys)
        return found

    # -- running it --------------------------------------------------------------------

    def _cursor(self, db: Connection, keys: tuple[str, ...] | None = None) -> tuple[_Compiled, Any]:
        compiled = self.compiled(db.dialect, keys)
        if compiled.autobegin and not db.in_transaction():
            db.begin()
        return compiled, db.connection.dbapi_connection.cursor()  # type: ignore[union-attr]

    def execute(self, db: Connection, params: Mapping[str, Any] | None = None) -> int:
        """Run it; returns how many rows it changed (an UPDATE's claim checks that)."""
        compiled, cursor = self._cursor(db)
        cursor.execute(compiled.sql, compiled.parameters(params or {}))
        count = int(cursor.rowcount)
        cursor.close()
        return count

    def all(self, db: Connection, params: Mapping[str, Any] | None = None) -> list[tuple[Any, ...]]:
        compiled, cursor = self._cursor(db)
        cursor.execute(compiled.sql, compiled.parameters(params or {}))
        rows = [compiled.row(raw) for raw in cursor.fetchall()]
        cursor.close()
        return rows

    def first(
        self, db: Connection, params: Mapping[str, Any] | None = None
    ) -> tuple[Any, ...] | None:
        compiled, cursor = self._cursor(db)
        cursor.execute(compiled.sql, compiled.parameters(params or {}))
        raw = cursor.fetchone()
        cursor.close()
        return None if raw is None else compiled.row(raw)

    def scalar(self, db: Connection, params: Mapping[str, Any] | None = None) -> Any:
        row = self.first(db, params)
        return None if row is None else row[0]

    def insert(self, db: Connection, rows: Sequence[Mapping[str, Any]]) -> None:
        """An INSERT of these rows (all with the same keys), at once."""
        if not rows:
            return
        compiled, cursor = self._cursor(db, tuple(rows[0]))
        if len(rows) == 1:
            cursor.execute(compiled.sql, compiled.parameters(rows[0]))
        else:
            cursor.executemany(compiled.sql, [compiled.parameters(row) for row in rows])
        cursor.close()


def _constant(value: Any) -> Any:
    return value


def _compile(statement: ClauseElement, dialect: Dialect, keys: tuple[str, ...] | None) -> _Compiled:
    defaults: dict[str, Callable[[], Any]] = {}
    column_keys: list[str] | None = None
    if keys is not None:
        if not isinstance(statement, Insert):
            raise TypeError("only an INSERT takes a row's keys")
        table = statement.table
        assert isinstance(table, Table)
        column_keys = list(keys)
        for column in table.columns:
            if column.key in keys or column.default is None:
                continue
            default = column.default
            if getattr(default, "is_scalar", False):
                defaults[column.key] = partial(_constant, default.arg)
            elif getattr(default, "is_callable", False):
                # SQLAlchemy wraps a column's default function to take an execution
                # context; these defaults (utcnow, dict) do not use it.
                defaults[column.key] = partial(default.arg, None)
            else:
                raise TypeError(f"column {column.key}: a default that runs in the database")
            column_keys.append(column.key)
    compiled = statement.compile(dialect=dialect, column_keys=column_keys)
    assert isinstance(compiled, SQLCompiler)
    if compiled.escaped_bind_names or "POSTCOMPILE" in compiled.string:
        raise TypeError(f"a statement this module cannot run as compiled: {compiled.string}")
    binds = compiled.binds
    names = tuple(compiled.positiontup or ()) if dialect.positional else tuple(binds)
    processors = []
    for name in names:
        bind = binds[name]
        processors.append(bind.type.dialect_impl(dialect).bind_processor(dialect))
        if name not in defaults and not bind.required:
            # A literal in the statement (``column == 5``) or a bindparam's own value.
            defaults[name] = partial(_constant, bind.effective_value)
    results: list[Processor] = []
    for column in getattr(statement, "selected_columns", ()):
        results.append(column.type.dialect_impl(dialect).result_processor(dialect, None))
    return _Compiled(
        sql=compiled.string,
        names=names,
        positional=dialect.positional,
        processors=tuple(processors),
        defaults=defaults,
        results=tuple(results),
        autobegin=dialect.name != "sqlite",
    )
