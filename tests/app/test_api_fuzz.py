"""Schemathesis generates requests, many of them malformed, for every endpoint of the
OpenAPI schema, the participant API and the admin API: no input may yield a 5xx, and
every answer must fit the schema the server publishes for it."""

from __future__ import annotations

from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis.core.failures import FailureGroup
from schemathesis.generation import GenerationMode
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
)

from app.db import get_sessionmaker
from app.main import create_app
from app.services.analysis import power
from app.services.review.dashboard import current_stimulus_set
from tests.app.admin_factory import RobotAnswers, add_participant
from tests.support.participant import CORRECT_ANSWERS, Bot, client_for, prepared_settings

PARTICIPANT_PATHS = "^/api/(sessions?|instructions|robots|demographics|complete|events)"
ADMIN_PATHS = "^/api/admin/"
CHECKS = [response_schema_conformance, content_type_conformance]


def _strategies(operation: Any) -> list[Any]:
    """Requests that fit the schema (to reach the handlers) and requests that break it."""
    return [
        operation.as_strategy(),
        operation.as_strategy(generation_mode=GenerationMode.NEGATIVE),
    ]


def _run(check: Callable[[], None], negative: bool) -> None:
    try:
        check()
    except Unsatisfiable:
        if not negative:
            raise  # an operation without inputs has no invalid form; any has a valid one


def _fuzz(
    schema: Any,
    headers_for: Callable[[Any], dict[str, str]],
    examples: int = 30,
    slow: tuple[str, ...] = (),
) -> Counter[int]:
    """Every operation of ``schema`` with ``examples`` generated cases (3 for the ``slow``
    paths); fails on a 5xx or an answer outside the schema; returns the statuses seen."""
    operations = [result.ok() for result in schema.get_all_operations()]
    failures: list[str] = []
    statuses: Counter[int] = Counter()
    for operation in operations:
        n = 3 if operation.path in slow else examples

        for negative, strategy in enumerate(_strategies(operation)):

            @given(case=strategy)
            @settings(max_examples=n, deadline=None, suppress_health_check=list(HealthCheck))
            def check(case: Any) -> None:
                # (No read timeout of the transport's: a power estimate at a large N
                # takes several seconds, and the fuzz is about input, not speed.)
                response = case.call(headers=headers_for(case), timeout=120)
                statuses[response.status_code] += 1
                label = f"{case.method} {case.formatted_path} {case.query!r} {case.body!r}"[:300]
                if response.status_code >= 500:
                    failures.append(f"{label}: {response.status_code} {response.text[:200]}")
                    return
                try:
                    case.validate_response(response, checks=CHECKS)
                except FailureGroup as exc:
                    failures.append(f"{label}: {str(exc)[:300]}")

            _run(check, bool(negative))
    assert not failures, failures[:5]
    return statuses


def test_no_participant_input_yields_a_server_error(
    database_url: str, tmp_path: Path, stimulus_bundle: Path
) -> None:
    app_settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with client_for(app_settings) as client:
        bot = Bot(client, "FUZZ")
        bot.start()
        bot.call("POST", "/api/instructions", json={"answers": CORRECT_ANSWERS})
        headers = dict(bot.headers)
    schema = schemathesis.openapi.from_asgi("/openapi.json", create_app(app_settings)).include(
        path_regex=PARTICIPANT_PATHS
    )
    assert len(list(schema.get_all_operations())) >= 12
    statuses = _fuzz(schema, lambda case: headers if case.path != "/api/sessions" else {})
    # The generated requests reached the handlers, not only the validation.
    assert statuses[422] > 0 and sum(n for code, n in statuses.items() if code < 300) > 0, statuses


def test_no_admin_input_yields_a_server_error(
    database_url: str, tmp_path: Path, stimulus_bundle: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The fuzz is about input, not the simulation's speed: a small budget keeps each
    # generated power request to about a second.
    monkeypatch.setattr(power, "REQUEST_BUDGET", 600)
    app_settings = prepared_settings(database_url, tmp_path / "var", stimulus_bundle)
    with get_sessionmaker(database_url)() as session:
        stimulus_set = current_stimulus_set(session)
        assert stimulus_set is not None
        for condition in ("belief", "static", "traversal"):
            add_participant(
                session,
                stimulus_set,
                condition=condition,
                robots={"A": RobotAnswers(selected=[0, 1], moves=[])},
            )
        session.commit()
    schema = (
        schemathesis.openapi.from_asgi("/openapi.json", create_app(app_settings))
        .include(path_regex=ADMIN_PATHS)
        # Starting a pilot runs simulated participants against the server in a thread.
        .exclude(method="POST", path="/api/admin/pilot")
    )
    assert len(list(schema.get_all_operations())) >= 14
    auth = {"Authorization": f"Bearer {app_settings.admin_token}"}
    # A power estimate simulates whole studies, a figure renders a chart, the archive
    # writes every table twice: fewer examples of those.
    slow = (
        "/api/admin/power",
        "/api/admin/analysis/figures/{name}.{fmt}",
        "/api/admin/export/archive",
    )
    statuses = _fuzz(schema, lambda case: auth, examples=20, slow=slow)
    assert statuses[422] > 0 and statuses[200] > 0, statuses
