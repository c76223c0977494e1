"""The participants list's bulk review and the deletion on request, in headless Chromium:
select every participant the filter matches, read the confirmation's total, approve; and
a participant's Delete button with its confirmation."""

from __future__ import annotations

import json
import uuid
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect
from sqlalchemy import select
from sqlalchemy.orm import Session

from app.db import build_engine
from app.models import StimulusSet
from app.services.study.study_config import DEFAULT_STUDY_CONFIG
from tests.app.admin_factory import add_participant
from tests.conftest import ARTIFACTS
from tests.e2e.test_admin_dashboard import login, secrets
from tests.support.server import LiveServer

pytestmark = pytest.mark.browser


@pytest.fixture
def server(start_live_server: Callable[..., LiveServer], tmp_path: Path) -> LiveServer:
    """A server of its own whose study config pays a base reward of 1.50 per approval."""
    config = json.loads(DEFAULT_STUDY_CONFIG.read_text())
    config["bonus"]["reward"] = 1.50
    path = tmp_path / "study_config.json"
    path.write_text(json.dumps(config))
    return start_live_server(env={"CALIB_STUDY_CONFIG": str(path)})


def seed(server: LiveServer, workers: list[str], **kwargs: Any) -> list[str]:
    """Finished participants (debug runs: never sent to a platform), their public ids."""
    engine = build_engine(f"sqlite:///{(server.var_dir / 'calib.sqlite3').as_posix()}")
    try:
        with Session(engine, expire_on_commit=False) as session:
            stimulus_set = session.scalars(select(StimulusSet)).first()
            assert stimulus_set is not None
            return [
                add_participant(
                    session, stimulus_set, worker_id=w, mode="debug", **kwargs
                ).public_id
                for w in workers
            ]
    finally:
        engine.dispose()


def api(server: LiveServer) -> httpx.Client:
    token = secrets(server)["admin_token"]
    return httpx.Client(
        base_url=server.base_url, headers={"Authorization": f"Bearer {token}"}, timeout=30
    )


def test_select_all_matching_confirm_the_total_and_approve(server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    tag = f"BULK{uuid.uuid4().hex[:6].upper()}"
    ids = seed(server, [f"{tag}-{i}" for i in range(3)])
    seed(server, ["OTHER-WORKER"])
    login(page, server)
    # Two rows a page: the filter matches three, the page shows two.
    page.goto(f"{server.base_url}/admin/participants?q={tag}&per_page=2")
    assert page.locator("input.bulk-select").count() == 2
    page.check("#bulk-select-all")
    expect(page.locator("#bulk-count")).to_have_text("2")
    page.click("#bulk-all-matching")
    expect(page.locator("#bulk-count")).to_have_text("3")

    page.fill("#bulk-form input[name=bonus]", "0.40")
    page.click("#bulk-review")
    dialog = page.locator("#bulk-confirm")
    expect(dialog).to_be_visible()
    # Three base rewards of 1.50 and three bonuses of 0.40.
    expect(page.locator("#bulk-confirm-count")).to_have_text("3")
    expect(page.locator("#bulk-confirm-reward")).to_have_text("4.50 USD")
    expect(page.locator("#bulk-confirm-bonus")).to_have_text("1.20 USD")
    expect(page.locator("#bulk-confirm-total")).to_have_text("5.70 USD")
    page.screenshot(path=str(ARTIFACTS / "admin-bulk-confirm.png"), full_page=True)

    with api(server) as client:
        # Nothing is stored before the confirmation, nor when it is cancelled.
        page.click("#bulk-cancel")
        expect(dialog).to_be_hidden()
        for pid in ids:
            assert client.get(f"/api/admin/participants/{pid}").json()["review"]["decision"] is None

        page.click("#bulk-review")
        expect(page.locator("#bulk-confirm-total")).to_have_text("5.70 USD")
        page.click("#bulk-send")
        expect(page.locator("#bulk-done")).to_contain_text("Stored 3 decisions")
        expect(page.locator("#bulk-count")).to_have_text("0")
        for pid in ids:
            stored = client.get(f"/api/admin/participants/{pid}").json()["review"]
            assert (stored["decision"], stored["bonus"]) == ("approve", "0.40")
        other = client.get("/api/admin/participants", params={"q": "OTHER-WORKER"}).json()
        other_review = client.get(f"/api/admin/participants/{other['items'][0]['id']}").json()
        assert other_review["review"]["decision"] is None
    assert page.js_errors == []


def test_the_delete_button_asks_first_then_deletes(server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    tag = f"DEL{uuid.uuid4().hex[:6].upper()}"
    doomed, spared = seed(server, [f"{tag}-GONE", f"{tag}-STAYS"])
    login(page, server)
    page.goto(f"{server.base_url}/admin/participants/{doomed}")
    dialog = page.locator("#delete-confirm")
    page.click("#delete-participant")
    expect(dialog).to_be_visible()
    expect(dialog).to_contain_text(f"{tag}-GONE")
    page.screenshot(path=str(ARTIFACTS / "admin-delete-confirm.png"), full_page=True)
    with api(server) as client:
        # Cancelled: nothing is deleted.
        page.click("#delete-cancel")
        expect(dialog).to_be_hidden()
        assert client.get(f"/api/admin/participants/{doomed}").status_code == 200

        page.click("#delete-participant")
        page.click("#delete-yes")
        page.wait_for_url(f"{server.base_url}/admin/participants?deleted={doomed}")
        expect(page.locator("#deleted-notice")).to_contain_text(doomed)
        assert client.get(f"/api/admin/participants/{doomed}").status_code == 404
        assert client.get(f"/api/admin/participants/{spared}").status_code == 200
        assert client.get("/api/admin/deletions").json()["total"] == 1

        # By worker ID: an unknown one is named, and nothing goes; then the real one.
        page.fill("#deletion-form input[name=worker_id]", "NOBODY-AT-ALL")
        page.click("#deletion-submit")
        page.click("#deletion-yes")
        expect(page.locator("#deletion-error")).to_contain_text("NOBODY-AT-ALL")
        page.fill("#deletion-form input[name=worker_id]", f"{tag}-stays".lower())
        page.click("#deletion-submit")
        expect(page.locator("#deletion-confirm")).to_be_visible()
        page.click("#deletion-yes")
        expect(page.locator("#deletion-done")).to_contain_text("Deleted 1 run")
        assert client.get(f"/api/admin/participants/{spared}").status_code == 404
        assert client.get("/api/admin/deletions").json()["total"] == 2
    assert [e for e in page.js_errors if "404" not in e] == []


def test_the_single_review_form_shares_the_admin_calls(server: LiveServer, page) -> None:  # type: ignore[no-untyped-def]
    (pid,) = seed(server, [f"ONE{uuid.uuid4().hex[:6].upper()}"])
    login(page, server)
    page.goto(f"{server.base_url}/admin/participants/{pid}")
    page.check("#review-form input[value=reject]")
    page.click("#review-save")
    # The server's refusal, naming the field.
    expect(page.locator("#review-error")).to_contain_text("reason:")
    page.check("#review-form input[value=approve]")
    page.fill("#review-form input[name=bonus]", "0.10")
    page.click("#review-save")
    expect(page.locator("#review-state")).to_contain_text("approve")
    expect(page.locator("#review-state")).to_contain_text("0.10")
    assert [e for e in page.js_errors if "422" not in e] == []
