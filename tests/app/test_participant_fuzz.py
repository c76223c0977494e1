"""Schemathesis generates requests, many of them malformed, for every participant endpoint
of the OpenAPI schema: no input may yield a 5xx."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import schemathesis
from hypothesis import HealthCheck, given, settings

from app.main import create_app
from tests.support.participant import CORRECT_ANSWERS, Bot, client_for, prepared_settings

PARTICIPANT_PATHS = "^/api/(sessions?|instructions|robots|demographics|complete|events)"


def test_no_input_yields_a_server_error(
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
    operations = [result.ok() for result in schema.get_all_operations()]
    assert len(operations) >= 12, [op.label for op in operations]
    failures: list[str] = []
    statuses: Counter[int] = Counter()
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(max_examples=30, deadline=None, suppress_health_check=list(HealthCheck))
        def check(case: Any) -> None:
            response = case.call(headers=headers if case.path != "/api/sessions" else {})
            statuses[response.status_code] += 1
            if response.status_code >= 500:
                failures.append(
                    f"{case.method} {case.formatted_path} {case.body!r}: {response.text[:200]}"
                )

        check()
    assert not failures, failures[:5]
    # The generated requests reached the handlers, not only the validation.
    assert statuses[422] > 0 and sum(n for code, n in statuses.items() if code < 300) > 0, statuses
