"""HITs on MTurk (docs/admin.md, "HITs"): what a HIT costs, CreateHIT's exact parameters
(botocore's Stubber), and ``python -m app hits`` and ``/api/admin/hits`` against the
stand-in MTurk over real HTTP (boto3 pointed at it by ``AWS_ENDPOINT_URL_MTURK``): the
exclusion of earlier participants, bad values refused before any call, the confirmation,
a create whose answer was lost made once, extending and expiring, and the migration."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Iterator
from datetime import UTC, datetime, timedelta
from decimal import Decimal
from pathlib import Path
from typing import Any

import pytest
from botocore.exceptions import ClientError
from botocore.stub import ANY, Stubber
from fastapi.testclient import TestClient
from sqlalchemy import func, inspect, select

from app.db import build_engine
from app.main import create_app
from app.models import MTurkHit, MTurkQualification
from app.services.recruitment import hits
from app.services.recruitment.platforms import MTurk, Platforms
from app.services.recruitment.schemas import HitCreateIn
from tests.app.admin_factory import AUTH, STRONG, add_participant
from tests.support.mturk import TEST_KEYS, MTurkStandIn, mturk_client

PROJECT_ROOT = Path(__file__).resolve().parents[2]
URL = "https://study.example.org/study"
CREATE = ("--reward", "0.50", "--assignments", "3", "--lifetime-hours", "24")


def spec(**changes: Any) -> hits.HitSpec:
    body = {"sandbox": False, "reward": "0.50", "assignments": 3, "lifetime_hours": 24}
    return HitCreateIn.model_validate({**body, **changes}).spec()


def records(world: dict[str, Any]) -> list[MTurkHit]:
    session = world["session"]
    session.rollback()  # a fresh transaction sees what other processes committed since
    return list(session.scalars(select(MTurkHit).order_by(MTurkHit.id)))


# -- the cost --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("reward", "assignments", "fee", "total"),
    [
        ("0.50", 9, "0.10", "5.40"),  # 20 % below 10 assignments
        ("0.50", 10, "0.20", "7.00"),  # 40 % from 10 on
        ("0.01", 1, "0.01", "0.02"),  # at least a cent an assignment
        ("0.13", 1, "0.03", "0.16"),  # 0.026 rounded half up
        ("1.23", 20, "0.49", "34.40"),  # 0.492 rounded down
        ("0.05", 4, "0.01", "0.24"),
    ],
)
def test_the_cost_follows_mturks_pricing(
    reward: str, assignments: int, fee: str, total: str
) -> None:
    price = hits.cost(Decimal(reward), assignments)
    assert (str(price.fee_per_assignment), str(price.total)) == (fee, total)
    assert price.total == price.rewards + price.fees


# -- CreateHIT's request, exactly ------------------------------------------------------------


def test_create_sends_exactly_these_parameters(world: dict[str, Any]) -> None:
    client = mturk_client()
    sent: list[dict[str, Any]] = []
    client.meta.events.register(
        "provide-client-params.mturk.CreateHIT", lambda params, **_k: sent.append(dict(params))
    )
    expected = {
        "MaxAssignments": 3,
        "AutoApprovalDelayInSeconds": 72 * 3600,
        "LifetimeInSeconds": 24 * 3600,
        "AssignmentDurationInSeconds": 3600,
        "Reward": "0.50",
        "Title": hits.DEFAULT_TITLE,
        "Keywords": hits.DEFAULT_KEYWORDS,
        "Description": hits.DEFAULT_DESCRIPTION,
        "Question": (
            '<ExternalQuestion xmlns="http://mechanicalturk.amazonaws.com/'
            'AWSMechanicalTurkDataSchemas/2006-07-14/ExternalQuestion.xsd">'
            "<ExternalURL>https://study.example.org/study?lab=1&amp;x=2</ExternalURL>"
            "<FrameHeight>800</FrameHeight></ExternalQuestion>"
        ),
        "QualificationRequirements": [
            {
                "QualificationTypeId": "000000000000000000L0",
                "Comparator": "GreaterThanOrEqualTo",
                "IntegerValues": [95],
                "ActionsGuarded": "DiscoverPreviewAndAccept",
            },
            {
                "QualificationTypeId": "00000000000000000071",
                "Comparator": "In",
                "LocaleValues": [{"Country": "US"}, {"Country": "CA"}],
                "ActionsGuarded": "DiscoverPreviewAndAccept",
            },
        ],
        "UniqueRequestToken": ANY,
    }
    answer = {"HIT": {"HITId": "3HIT" + "A" * 26, "HITTypeId": "3TYPE", "MaxAssignments": 3}}
    with Stubber(client) as stubber:
        stubber.add_response("create_hit", answer, expected)
        created = hits.create(
            world["session"],
            MTurk(client, sandbox=False),
            spec(locales=["US", "CA"]),
            "https://study.example.org/study?lab=1&x=2",
        )
        stubber.assert_no_pending_responses()
    [record] = records(world)
    assert created.record.id == record.id
    assert (record.status, record.hit_id, record.sandbox) == ("created", "3HIT" + "A" * 26, False)
    # The token sent is the one stored before the call (a retry sends it again).
    assert sent[0]["UniqueRequestToken"] == record.unique_token
    assert len(record.unique_token) <= 64


def test_a_refused_create_is_stored_as_failed(world: dict[str, Any]) -> None:
    client = mturk_client()
    with Stubber(client) as stubber:
        stubber.add_client_error(
            "create_hit", "RequestError", "Your account balance is insufficient."
        )
        with pytest.raises(hits.HitError, match="balance is insufficient") as refused:
            hits.create(world["session"], MTurk(client, sandbox=True), spec(sandbox=True), URL)
    assert refused.value.kind == "refused"
    [record] = records(world)
    assert (record.status, record.hit_id, record.sandbox) == ("failed", None, True)
    assert "insufficient" in (record.error or "")


def test_a_used_token_refused_without_the_hit_id_is_not_a_failure(world: dict[str, Any]) -> None:
    """MTurk's refusal of a used token means the HIT exists: without its id in the message it
    stays pending (never failed, never created again), and the message says where to look."""
    client = mturk_client()
    with Stubber(client) as stubber:
        stubber.add_client_error(
            "create_hit", "RequestError", "AWS.MechanicalTurk.HitAlreadyExists: duplicate request"
        )
        with pytest.raises(hits.HitError, match="not created twice") as refused:
            hits.create(world["session"], MTurk(client, sandbox=False), spec(), URL)
    assert "hits list" in str(refused.value)
    [record] = records(world)
    assert (record.status, record.hit_id) == ("pending", None)


# -- the stand-in ----------------------------------------------------------------------------


def test_the_stand_in_refuses_a_reused_token_naming_the_hit(mturk: MTurkStandIn) -> None:
    client = mturk_client(mturk.url)
    params = hits.create_request(spec(), URL, None)
    first = client.create_hit(**params, UniqueRequestToken="token-1")["HIT"]
    with pytest.raises(ClientError) as again:
        client.create_hit(**params, UniqueRequestToken="token-1")
    assert again.value.response["Error"]["Code"] == "RequestError"
    assert first["HITId"] in again.value.response["Error"]["Message"]
    assert len(mturk.hits) == 1
    # Another token is another HIT.
    client.create_hit(**params, UniqueRequestToken="token-2")
    assert len(mturk.hits) == 2
    listed = client.list_hits(MaxResults=1)
    assert listed["NumResults"] == 1 and listed["NextToken"]


def test_the_endpoint_variable_wins_for_the_sandbox_too(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """``AWS_ENDPOINT_URL_MTURK`` (boto3's own variable) points the client at a local MTurk
    whether the sandbox or the live endpoint is asked for; unset, each is MTurk's own."""
    from app.config import Settings

    keys = {"mturk_access_key_id": "AKIATEST", "mturk_secret_access_key": "s"}
    settings = Settings(var_dir=tmp_path, **keys)
    sandbox = MTurk.from_settings(settings, sandbox=True)
    assert sandbox is not None and sandbox.sandbox is True
    assert sandbox.client.meta.endpoint_url == (
        "https://mturk-requester-sandbox.us-east-1.amazonaws.com"
    )
    monkeypatch.setenv("AWS_ENDPOINT_URL_MTURK", "http://127.0.0.1:9")
    for wanted in (True, False):
        made = MTurk.from_settings(settings, sandbox=wanted)
        assert made is not None and made.sandbox is wanted
        assert made.client.meta.endpoint_url == "http://127.0.0.1:9"


# -- excluding earlier participants ----------------------------------------------------------


def test_exclude_previous_qualifies_every_earlier_worker(
    world: dict[str, Any], mturk: MTurkStandIn
) -> None:
    session, stimulus_set = world["session"], world["set"]
    for worker in ("WEARLY1", "WEARLY2"):
        add_participant(session, stimulus_set, worker_id=worker)
    add_participant(session, stimulus_set, worker_id="WTESTER", mode="sandbox")
    prolific = add_participant(session, stimulus_set, worker_id="PIDSOMEONE")
    prolific.source = "prolific"
    session.commit()
    client = MTurk(mturk_client(mturk.url), sandbox=False)

    created = hits.create(session, client, spec(exclude_previous=True), URL)
    [type_id] = mturk.qualification_types
    assert sorted(w for (_t, w) in mturk.worker_qualifications) == ["WEARLY1", "WEARLY2"]
    requirement = mturk.hits[created.record.hit_id or ""]["QualificationRequirements"][-1]
    assert requirement == {
        "QualificationTypeId": type_id,
        "Comparator": "DoesNotExist",
        "ActionsGuarded": "DiscoverPreviewAndAccept",
    }
    assert created.record.excluded_workers == 2
    stored = session.scalars(select(MTurkQualification)).one()
    assert (stored.qualification_type_id, stored.sandbox) == (type_id, False)

    # A later participant is kept out of the next HIT too; the type is not made again.
    add_participant(session, stimulus_set, worker_id="WLATER")
    hits.create(session, client, spec(exclude_previous=True, assignments=4), URL)
    assert len(mturk.calls("CreateQualificationType")) == 1
    assert ("WLATER" in {w for (_t, w) in mturk.worker_qualifications}) is True
    # Without the option, no qualification of ours is required.
    plain = hits.create(session, client, spec(assignments=5), URL)
    ids = [
        q["QualificationTypeId"]
        for q in mturk.hits[plain.record.hit_id or ""]["QualificationRequirements"]
    ]
    assert type_id not in ids


# -- the command -----------------------------------------------------------------------------


def run_cli(
    world: dict[str, Any],
    mturk: MTurkStandIn | None,
    *args: str,
    stdin: str = "",
    env: dict[str, str] | None = None,
) -> subprocess.CompletedProcess[str]:
    settings = world["settings"]
    environment = {
        k: v for k, v in os.environ.items() if not k.startswith("CALIB_") and "AWS" not in k
    }
    environment.update(
        CALIB_DATABASE_URL=settings.resolved_database_url,
        CALIB_VAR_DIR=str(settings.var_dir),
        CALIB_SECRET_KEY=STRONG["secret_key"],
        **(env or {}),
    )
    if mturk is not None:
        environment.update(
            CALIB_MTURK_ACCESS_KEY_ID=TEST_KEYS["aws_access_key_id"],
            CALIB_MTURK_SECRET_ACCESS_KEY=TEST_KEYS["aws_secret_access_key"],
            AWS_ENDPOINT_URL_MTURK=mturk.url,
        )
    return subprocess.run(
        [sys.executable, "-m", "app", "hits", *args],
        cwd=PROJECT_ROOT,
        env=environment,
        input=stdin,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize(
    ("bad", "message"),
    [
        (("--reward", "0.001"), "--reward: must be at least 0.01 USD (MTurk's minimum reward)"),
        (("--reward", "0"), "--reward: must be at least 0.01 USD"),
        (("--reward", "0.105"), "--reward: must be whole cents"),
        (("--assignments", "0"), "--assignments: must be at least 1"),
        (("--lifetime-hours", "8761"), "--lifetime-hours: must be at most 8760 hours (a year"),
        (("--url", "http://study.example.org/study"), "--url: must be an https:// URL"),
    ],
)
def test_bad_values_are_refused_before_any_call(
    world: dict[str, Any], mturk: MTurkStandIn, bad: tuple[str, str], message: str
) -> None:
    options = dict(zip(CREATE[::2], CREATE[1::2], strict=True))
    options.update({bad[0]: bad[1]})
    args = [x for kv in options.items() for x in kv]
    if "--url" not in options:
        args += ["--url", URL]
    out = run_cli(world, mturk, "create", "--live", *args, "--yes")
    assert out.returncode != 0
    assert message in out.stderr, out.stderr
    assert mturk.operations == []
    assert records(world) == []


def test_create_shows_the_cost_and_asks_first(world: dict[str, Any], mturk: MTurkStandIn) -> None:
    declined = run_cli(world, mturk, "create", "--live", *CREATE, "--url", URL, stdin="n\n")
    assert declined.returncode == 1
    assert "3 assignments x 0.50 USD = 1.50 USD + MTurk's fee 20 % (0.10 USD each) = 0.30 USD" in (
        declined.stdout
    )
    assert "total:       1.80 USD" in declined.stdout
    assert "Create this HIT for 1.80 USD? [y/N]" in declined.stdout
    assert "not created" in declined.stderr
    assert mturk.operations == [] and records(world) == []

    # No answer at all (stdin closed) is no as well.
    assert run_cli(world, mturk, "create", "--live", *CREATE, "--url", URL).returncode == 1
    assert mturk.operations == []

    accepted = run_cli(world, mturk, "create", "--live", *CREATE, "--url", URL, stdin="y\n")
    assert accepted.returncode == 0, accepted.stderr
    [hit] = mturk.hits.values()
    assert f"created HIT {hit['HITId']} (LIVE)" in accepted.stdout
    assert (hit["Reward"], hit["MaxAssignments"]) == ("0.50", 3)
    assert hit["Expiration"] - hit["CreationTime"] == pytest.approx(24 * 3600)
    [record] = records(world)
    assert (record.hit_id, record.status) == (hit["HITId"], "created")

    # Ten assignments: the 40 % fee.
    big = run_cli(
        world,
        mturk,
        "create",
        "--sandbox",
        "--reward",
        "1.00",
        "--assignments",
        "10",
        "--lifetime-hours",
        "2",
        "--url",
        URL,
        stdin="n\n",
    )
    assert "MTurk's fee 40 % (0.40 USD each) = 4.00 USD" in big.stdout
    assert "total:       14.00 USD" in big.stdout
    assert "sandbox endpoint" in big.stdout


def test_the_study_url_comes_from_the_public_url(
    world: dict[str, Any], mturk: MTurkStandIn
) -> None:
    missing = run_cli(world, mturk, "create", "--live", *CREATE, "--yes")
    assert missing.returncode != 0
    assert "CALIB_PUBLIC_URL" in missing.stderr and "--url" in missing.stderr
    assert mturk.operations == []

    env = {"CALIB_PUBLIC_URL": "https://calib.example.org/"}
    out = run_cli(world, mturk, "create", "--live", *CREATE, "--yes", env=env)
    assert out.returncode == 0, out.stderr
    [hit] = mturk.hits.values()
    assert "<ExternalURL>https://calib.example.org/study</ExternalURL>" in hit["Question"]
    assert "study URL:   https://calib.example.org/study" in out.stdout


def test_without_credentials_nothing_is_created(world: dict[str, Any]) -> None:
    out = run_cli(world, None, "create", "--live", *CREATE, "--url", URL, "--yes")
    assert out.returncode != 0 and "no MTurk credentials" in out.stderr
    assert records(world) == []
    # The list is the HITs this server stored, and says why.
    world["session"].add(
        MTurkHit(
            hit_id="3STOREDHIT",
            title="stored",
            url=URL,
            reward="0.50",
            max_assignments=3,
            request={},
            unique_token="stored-token",
            status="created",
        )
    )
    world["session"].commit()
    listed = run_cli(world, None, "list", "--live")
    assert listed.returncode == 0, listed.stderr
    assert "only the HITs stored by this server are listed" in listed.stdout
    row = next(line for line in listed.stdout.splitlines() if line.startswith("3STOREDHIT"))
    assert "not listed by MTurk" in row


def test_the_command_keeps_earlier_workers_out(world: dict[str, Any], mturk: MTurkStandIn) -> None:
    for worker in ("WBEFORE1", "WBEFORE2"):
        add_participant(world["session"], world["set"], worker_id=worker)
    out = run_cli(
        world, mturk, "create", "--live", *CREATE, "--url", URL, "--exclude-previous", "--yes"
    )
    assert out.returncode == 0, out.stderr
    assert "; 2 earlier participants kept out" in out.stdout
    assert sorted(w for (_t, w) in mturk.worker_qualifications) == ["WBEFORE1", "WBEFORE2"]
    [hit] = mturk.hits.values()
    assert hit["QualificationRequirements"][-1]["Comparator"] == "DoesNotExist"


def test_a_create_whose_answer_was_lost_makes_one_hit(
    world: dict[str, Any], mturk: MTurkStandIn
) -> None:
    """MTurk makes the HIT and the answer is lost: botocore sends the request again, with the
    same UniqueRequestToken, MTurk refuses it naming the HIT, and the command reports it."""
    mturk.lose_answers.append("CreateHIT")
    out = run_cli(world, mturk, "create", "--live", *CREATE, "--url", URL, "--yes")
    assert out.returncode == 0, out.stderr
    [hit_id] = mturk.hits
    first, second = mturk.calls("CreateHIT")
    assert first["UniqueRequestToken"] == second["UniqueRequestToken"]
    assert f"MTurk had already created HIT {hit_id} for this request" in out.stdout
    assert "not created twice" in out.stdout
    assert f"created HIT {hit_id}" in out.stdout
    [record] = records(world)
    assert (record.hit_id, record.status, record.unique_token) == (
        hit_id,
        "created",
        first["UniqueRequestToken"],
    )


def test_a_create_without_an_answer_is_retried_with_its_token(
    world: dict[str, Any], mturk: MTurkStandIn
) -> None:
    """No answer at all (every attempt lost): the HIT is left pending, and the same create run
    again sends the same token, so MTurk still has one HIT."""
    mturk.lose_answers.extend(["CreateHIT"] * 20)
    lost = run_cli(world, mturk, "create", "--live", *CREATE, "--url", URL, "--yes")
    assert lost.returncode != 0
    # botocore's attempts, all unanswered
    assert 2 <= len(mturk.calls("CreateHIT")) < 20
    mturk.lose_answers.clear()
    assert "no answer from MTurk" in lost.stderr and "same UniqueRequestToken" in lost.stderr
    [pending] = records(world)
    assert pending.status == "pending"
    again = run_cli(world, mturk, "create", "--live", *CREATE, "--url", URL, "--yes")
    assert again.returncode == 0, again.stderr
    assert len(mturk.hits) == 1
    assert {c["UniqueRequestToken"] for c in mturk.calls("CreateHIT")} == {pending.unique_token}
    [record] = records(world)
    assert (record.id, record.status) == (pending.id, "created")


def test_list_extend_and_expire(world: dict[str, Any], mturk: MTurkStandIn) -> None:
    created = run_cli(world, mturk, "create", "--live", *CREATE, "--url", URL, "--yes", "--json")
    assert created.returncode == 0, created.stderr
    [hit_id] = mturk.hits
    # --json: the HIT alone on stdout, the summary on stderr
    assert json.loads(created.stdout)["hit"]["hit_id"] == hit_id
    assert "total:       1.80 USD" in created.stderr
    # A HIT made elsewhere on the same account is listed too, marked as not ours.
    other = mturk_client(mturk.url).create_hit(**hits.create_request(spec(), URL, None))["HIT"]

    listed = run_cli(world, mturk, "list", "--live")
    assert listed.returncode == 0, listed.stderr
    lines = listed.stdout.splitlines()
    assert lines[0].split() == [
        "HIT",
        "title",
        "status",
        "available",
        "pending",
        "completed",
        "expiration",
        "endpoint",
    ]
    ours = next(line for line in lines if line.startswith(hit_id))
    assert "Assignable" in ours and ours.rstrip().endswith("live")
    theirs = next(line for line in lines if line.startswith(other["HITId"]))
    assert theirs.rstrip().endswith("live *")
    as_json = json.loads(run_cli(world, mturk, "list", "--live", "--json").stdout)
    row = next(h for h in as_json["hits"] if h["hit_id"] == hit_id)
    assert (row["available"], row["pending"], row["completed"], row["recorded"]) == (3, 0, 0, True)

    before = mturk.hits[hit_id]["Expiration"]
    extended = run_cli(world, mturk, "extend", hit_id, "--assignments", "2", "--hours", "12")
    assert extended.returncode == 0, extended.stderr
    assert mturk.hits[hit_id]["MaxAssignments"] == 5
    assert mturk.hits[hit_id]["Expiration"] == pytest.approx(before + 12 * 3600, abs=2)
    assert mturk.calls("CreateAdditionalAssignmentsForHIT")[0]["UniqueRequestToken"]
    assert records(world)[0].max_assignments == 5

    # MTurk's own rule: a HIT made with fewer than 10 assignments never reaches 10.
    refused = run_cli(world, mturk, "extend", hit_id, "--assignments", "5")
    assert refused.returncode != 0
    assert "fewer than 10 assignments cannot be extended" in refused.stderr
    nothing = run_cli(world, mturk, "extend", hit_id)
    assert nothing.returncode != 0 and "give assignments to add, hours" in nothing.stderr

    expired = run_cli(world, mturk, "expire", hit_id)
    assert expired.returncode == 0, expired.stderr
    [call] = [c for c in mturk.calls("UpdateExpirationForHIT") if c["ExpireAt"] < before - 86400]
    assert call["HITId"] == hit_id
    assert datetime.fromtimestamp(call["ExpireAt"], UTC) < datetime.now(UTC) - timedelta(days=365)
    assert mturk.hits[hit_id]["HITStatus"] == "Reviewable"
    assert "Reviewable" in expired.stdout
    assert records(world)[0].expires_at is not None
    assert records(world)[0].expires_at < datetime.now(UTC) + timedelta(seconds=5)  # type: ignore[operator]

    unknown = run_cli(world, mturk, "expire", "3NOSUCHHIT")
    assert unknown.returncode != 0 and "does not exist" in unknown.stderr


# -- the API ---------------------------------------------------------------------------------


@pytest.fixture
def api(world: dict[str, Any], mturk: MTurkStandIn) -> Iterator[TestClient]:
    settings = world["settings"].model_copy(update={"public_url": "https://calib.example.org"})
    platforms = Platforms(mturk=MTurk(mturk_client(mturk.url), sandbox=False))
    with TestClient(create_app(settings, platforms)) as client:
        yield client


BODY = {"sandbox": False, "reward": "0.75", "assignments": 4, "lifetime_hours": 48}


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("reward", "0.001", "at least 0.01 USD"),
        ("reward", -1, "at least 0.01 USD"),
        ("assignments", 0, "at least 1"),
        ("lifetime_hours", 24 * 366, "at most 8760 hours"),
        ("lifetime_hours", 0, "more than 0 hours"),
        ("sandbox", "yes", "boolean"),
        ("locales", ["usa"], "pattern"),
    ],
)
def test_the_api_refuses_bad_values_naming_the_field(
    api: TestClient,
    world: dict[str, Any],
    mturk: MTurkStandIn,
    field: str,
    value: Any,
    message: str,
) -> None:
    for path in ("/api/admin/hits", "/api/admin/hits/quote"):
        out = api.post(path, json={**BODY, field: value}, headers=AUTH)
        assert out.status_code == 422, out.text
        [error] = out.json()["detail"]
        assert error["loc"][:2] == ["body", field] and message in error["msg"]
    assert mturk.operations == [] and records(world) == []


def test_the_api_quotes_creates_lists_extends_and_expires(
    api: TestClient, world: dict[str, Any], mturk: MTurkStandIn
) -> None:
    quote = api.post("/api/admin/hits/quote", json=BODY, headers=AUTH)
    assert quote.status_code == 200, quote.text
    assert quote.json()["cost"] == {
        "reward": "0.75",
        "assignments": 4,
        "fee_rate": "0.20",
        "fee_per_assignment": "0.15",
        "rewards": "3.00",
        "fees": "0.60",
        "total": "3.60",
    }
    assert quote.json()["url"] == "https://calib.example.org/study"
    assert mturk.operations == []

    created = api.post("/api/admin/hits", json=BODY, headers=AUTH)
    assert created.status_code == 200, created.text
    hit = created.json()["hit"]
    assert hit["hit_id"] in mturk.hits and hit["status"] == "Assignable"
    assert (hit["available"], hit["sandbox"], hit["recorded"]) == (4, False, True)
    assert created.json()["cost"]["total"] == "3.60"

    listed = api.get("/api/admin/hits", headers=AUTH).json()
    assert [h["hit_id"] for h in listed["hits"]] == [hit["hit_id"]]
    assert listed["credentials"] is True and listed["sandbox"] is False

    hit_path = f"/api/admin/hits/{hit['hit_id']}"
    extended = api.post(f"{hit_path}/extend", json={"add_assignments": 3}, headers=AUTH)
    assert extended.status_code == 200, extended.text
    assert (extended.json()["max_assignments"], extended.json()["available"]) == (7, 7)
    nothing = api.post(f"{hit_path}/extend", json={}, headers=AUTH)
    assert nothing.status_code == 422 and nothing.json()["detail"][0]["loc"] == [
        "body",
        "extend_hours",
    ]
    too_many = api.post(f"{hit_path}/extend", json={"add_assignments": 3}, headers=AUTH)
    assert too_many.status_code == 502 and "fewer than 10" in too_many.json()["detail"]

    expired = api.post(f"{hit_path}/expire", json={}, headers=AUTH)
    assert expired.status_code == 200, expired.text
    assert expired.json()["status"] == "Reviewable"

    # The sandbox has no client here (no credentials in the settings): 409, nothing stored.
    sandbox = api.post("/api/admin/hits", json={**BODY, "sandbox": True}, headers=AUTH)
    assert sandbox.status_code == 409 and "no MTurk credentials" in sandbox.json()["detail"]
    assert len(records(world)) == 1
    # Credentials are needed for every HIT route.
    assert api.get("/api/admin/hits").status_code == 401
    assert api.post("/api/admin/hits", json=BODY).status_code == 401


def test_the_api_needs_a_study_url(world: dict[str, Any], mturk: MTurkStandIn) -> None:
    platforms = Platforms(mturk=MTurk(mturk_client(mturk.url), sandbox=False))
    with TestClient(create_app(world["settings"], platforms)) as client:
        out = client.post("/api/admin/hits", json=BODY, headers=AUTH)
        assert out.status_code == 409 and "CALIB_PUBLIC_URL" in out.json()["detail"]
        quote = client.post("/api/admin/hits/quote", json=BODY, headers=AUTH).json()
        assert quote["url"] is None and "CALIB_PUBLIC_URL" in quote["url_error"]
        given = client.post(
            "/api/admin/hits", json={**BODY, "url": "https://lab.example.org/study"}, headers=AUTH
        )
        assert given.status_code == 200, given.text
    assert mturk.operations[-1].name == "CreateHIT"
    assert "https://lab.example.org/study" in mturk.operations[-1].body["Question"]


def test_closing_recruitment_expires_the_hits_created_here(
    world: dict[str, Any], mturk: MTurkStandIn
) -> None:
    client = MTurk(mturk_client(mturk.url), sandbox=False)
    ours = hits.create(world["session"], client, spec(), URL).record.hit_id or ""
    sandbox_client = MTurk(mturk_client(mturk.url), sandbox=True)
    other = hits.create(world["session"], sandbox_client, spec(sandbox=True), URL).record.hit_id
    with TestClient(create_app(world["settings"], Platforms(mturk=client))) as api:
        out = api.post("/api/admin/recruitment", json={"open": False}, headers=AUTH)
        assert out.status_code == 200
        api.app.state.runtime.background.wait()
    expired = {c["HITId"] for c in mturk.calls("UpdateExpirationForHIT")}
    assert ours in expired and other not in expired  # the sandbox's HIT is not of this endpoint
    assert mturk.hits[ours]["HITStatus"] == "Reviewable"
    assert mturk.hits[other or ""]["HITStatus"] == "Assignable"


# -- the migration ---------------------------------------------------------------------------


def test_the_migration_adds_the_hit_tables_and_reverses(world: dict[str, Any]) -> None:
    from alembic import command

    from app.migrate import alembic_config

    url = world["settings"].resolved_database_url
    session = world["session"]
    session.add(
        MTurkHit(
            hit_id="3STORED",
            title="t",
            url=URL,
            reward="0.50",
            max_assignments=3,
            request={},
            unique_token="token",
        )
    )
    session.add(MTurkQualification(sandbox=True, qualification_type_id="3QUAL", name="q"))
    session.commit()
    session.close()
    config = alembic_config(url)
    command.downgrade(config, "0006")
    engine = build_engine(url)
    try:
        tables = set(inspect(engine).get_table_names())
        assert not {"mturk_hit", "mturk_qualification"} & tables
        assert "participant" in tables
    finally:
        engine.dispose()
    command.upgrade(config, "head")
    engine = build_engine(url)
    try:
        assert {"mturk_hit", "mturk_qualification"} <= set(inspect(engine).get_table_names())
        with engine.connect() as connection:
            assert connection.scalar(select(func.count()).select_from(MTurkHit)) == 0
    finally:
        engine.dispose()
