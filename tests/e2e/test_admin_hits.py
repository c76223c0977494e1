"""The dashboard's HITs page in headless Chromium, against the real server and the stand-in
MTurk (boto3 pointed at it by ``AWS_ENDPOINT_URL_MTURK``): a bad reward refused with the
field named, the cost shown before creating, a declined confirmation that creates nothing,
then a HIT created, extended and expired from its row."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from playwright.sync_api import expect

from tests.e2e.test_admin_dashboard import secrets
from tests.support.mturk import TEST_KEYS, MTurkStandIn
from tests.support.server import LiveServer

pytestmark = pytest.mark.browser


@pytest.fixture
def mturk() -> Iterator[MTurkStandIn]:
    server = MTurkStandIn().start()
    yield server
    server.stop()


def login_to(page: Any, server: LiveServer, path: str) -> None:
    page.goto(f"{server.base_url}{path}")
    assert "/admin/login" in page.url
    page.fill("input[name=password]", secrets(server)["admin_password"])
    page.click("button[type=submit]")
    page.wait_for_url(f"{server.base_url}{path}")


def test_the_hits_page_creates_extends_and_expires_a_hit(
    start_live_server: Callable[..., LiveServer], mturk: MTurkStandIn, page: Any
) -> None:
    server = start_live_server(
        env={
            "CALIB_MTURK_ACCESS_KEY_ID": TEST_KEYS["aws_access_key_id"],
            "CALIB_MTURK_SECRET_ACCESS_KEY": TEST_KEYS["aws_secret_access_key"],
            "CALIB_MTURK_SANDBOX": "true",
            "CALIB_PUBLIC_URL": "https://study.example.org",
            "AWS_ENDPOINT_URL_MTURK": mturk.url,
        }
    )
    login_to(page, server, "/admin/hits")
    expect(page.locator("#hits-status")).to_have_text("0 HIT(s) on MTurk's sandbox endpoint.")
    expect(page.locator("nav a[aria-current=page]")).to_have_text("HITs")
    expect(page.locator("#hit-create")).to_contain_text(
        "MTurk's fee (20 %, 40 % for 10 or more assignments, at least 0.01 USD an assignment)"
    )

    form = page.locator("#hit-create-form")
    # Below MTurk's minimum: the server refuses it, naming the field, before any call.
    form.locator("input[name=reward]").fill("0.001")
    page.click("#hit-quote")
    expect(page.locator("#hit-error")).to_contain_text(
        "reward: Value error, must be at least 0.01 USD"
    )
    assert [op.name for op in mturk.operations if op.name != "ListHITs"] == []

    form.locator("input[name=reward]").fill("1.50")
    form.locator("input[name=assignments]").fill("4")
    page.click("#hit-quote")
    cost = "4 × 1.50 USD = 6.00 USD + MTurk's fee 20 % (0.30 USD each) = 1.20 USD; total 7.20 USD"
    expect(page.locator("#hit-cost")).to_contain_text(cost)
    expect(page.locator("#hit-error")).to_be_hidden()

    # Declined: nothing is created.
    questions: list[str] = []

    def decline(dialog: Any) -> None:
        questions.append(dialog.message)
        dialog.dismiss()

    page.once("dialog", decline)
    page.click("#hit-create-button")
    expect(page.locator("#hit-cost")).to_contain_text(cost)
    page.wait_for_timeout(300)
    assert questions == ["Create this HIT on the sandbox for 7.20 USD?"]
    assert mturk.hits == {}

    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#hit-create-button")
    expect(page.locator("#hit-created")).to_contain_text("Created HIT")
    [hit_id] = mturk.hits
    hit = mturk.hits[hit_id]
    assert (hit["Reward"], hit["MaxAssignments"]) == ("1.50", 4)
    assert "<ExternalURL>https://study.example.org/study</ExternalURL>" in hit["Question"]
    assert hit["QualificationRequirements"][-1]["Comparator"] == "DoesNotExist"

    row = page.locator(f"#hits-table tr[data-hit-id='{hit_id}']")
    expect(row.locator(".hit-status")).to_have_text("Assignable")
    expect(row.locator("td").nth(3)).to_have_text("4")
    expect(row.locator("td").nth(7)).to_have_text("sandbox")

    row.locator(".hit-more").fill("2")
    row.locator(".hit-hours").fill("24")
    row.locator(".hit-extend").click()
    expect(row.locator("td").nth(3)).to_have_text("6")
    assert mturk.hits[hit_id]["MaxAssignments"] == 6

    page.once("dialog", lambda dialog: dialog.accept())
    row.locator(".hit-expire").click()
    expect(row.locator(".hit-status")).to_have_text("Reviewable")
    # The browser logs the refused reward's 422 as a failed load; nothing else went wrong.
    assert [e for e in page.js_errors if "status of 422" not in e] == []
