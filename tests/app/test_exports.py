"""Exports round-trip through pandas (every table in CSV and JSON) and through R's
read.csv; the archive with its data dictionary; pseudonymised worker ids unless asked
otherwise; no CSV cell a spreadsheet would run as a formula."""

from __future__ import annotations

import csv
import io
import json
import re
import shutil
import subprocess
import zipfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pandas as pd
import pytest
from fastapi.testclient import TestClient
from sqlalchemy import select

from app.main import create_app
from app.models import Demographics, DemoView
from app.services.review.exports import DICTIONARY, FORMULA_STARTS, TABLES, pseudonym
from tests.app.admin_factory import (
    AUTH,
    BEST_GAME,
    RATINGS,
    SLOW_GAME,
    STRONG,
    RobotAnswers,
    add_participant,
    reachable_queries,
    session_for,
    settings_for,
    store_bundle,
)
from tests.support.requirements import unavailable


@pytest.fixture
def client(database_url: str, tmp_path: Path) -> Iterator[tuple[TestClient, dict[str, Any]]]:
    settings = settings_for(database_url, tmp_path)
    session = session_for(settings)
    stimulus_set = store_bundle(session)
    people = []
    for k, condition in enumerate(("belief", "static", "traversal")):
        robots = {
            r: RobotAnswers(
                selected=reachable_queries(stimulus_set, r)[: 2 + k],
                moves=BEST_GAME if k != 1 else SLOW_GAME,
                ratings=RATINGS,
            )
            for r in ("C", "A", "B")
        }
        people.append(
            add_participant(
                session, stimulus_set, condition=condition, robots=robots, worker_id=f"WORKER{k}"
            )
        )
    people.append(
        add_participant(
            session,
            stimulus_set,
            status="active",
            robots={"A": RobotAnswers(selected=[1, 2])},
            worker_id="WORKER-PARTIAL",
        )
    )
    add_participant(session, stimulus_set, mode="debug", worker_id="PILOT")
    with TestClient(create_app(settings)) as test_client:
        yield test_client, {"people": people, "set": stimulus_set}
    session.close()


EXPECTED_ROWS = {
    # 4 live participants: 3 complete (3 robots), 1 partial (robot A only).
    "participants": 4,
    "observations": 10,  # one per participant x robot of its robot order (the partial one: A)
    "moves": 3 * 2 * 2 + 3 * 3,
    "ratings": 3 * 3 * 4,
    "views": 3 * 3 + 1,
    "demographics": 3,
}


def read(client: TestClient, table: str, fmt: str, extra: str = "") -> pd.DataFrame:
    response = client.get(f"/api/admin/export?table={table}&format={fmt}{extra}", headers=AUTH)
    assert response.status_code == 200, response.text
    if fmt == "csv":
        assert response.headers["content-type"].startswith("text/csv")
        return pd.read_csv(io.StringIO(response.text))
    return pd.read_json(io.StringIO(response.text), orient="records")


@pytest.mark.parametrize("table", TABLES)
def test_each_table_round_trips_through_pandas(
    client: tuple[TestClient, dict[str, Any]], table: str
) -> None:
    test_client, data = client
    from_csv = read(test_client, table, "csv")
    from_json = read(test_client, table, "json")
    columns = [c.name for c in DICTIONARY[table][1]]
    assert list(from_csv.columns) == columns
    assert len(from_csv) == len(from_json)
    if table in EXPECTED_ROWS:
        assert len(from_csv) == EXPECTED_ROWS[table]
    if table == "estimates":
        n_queries = {r: len(data["set"].bundle["robots"][r]["query_points"]) for r in "ABC"}
        assert len(from_csv) == 3 * sum(n_queries.values()) + n_queries["A"]
        assert from_csv["selected"].dtype == bool
        assert from_csv["reachable"].dtype == bool
        assert (from_csv["correct"] == (from_csv["selected"] == from_csv["reachable"])).all()
    if table == "observations":
        assert from_csv["iou"].dtype == float
        assert from_csv["excluded"].dtype == bool
        complete = from_csv[from_csv["status"] == "completed"]
        assert complete["reward"].notna().all()
        assert set(complete["reward"]) == {2.0, 0.0}
        assert from_csv["reachability"].dropna().astype(int).eq(6).all()
        partial = from_csv[from_csv["status"] == "active"]
        assert partial["iou"].notna().sum() == 1 and partial["reward"].isna().all()
    if table == "ratings":
        assert from_csv["value"].dtype.kind == "i"
    if table == "participants":
        assert from_csv["duration_minutes"].dtype == float
        assert "WORKER0" not in set(from_csv["worker"])
        assert pseudonym(STRONG["secret_key"], "WORKER0") in set(from_csv["worker"])
        assert set(from_csv["mode"]) == {"live"}


def test_identify_and_modes(client: tuple[TestClient, dict[str, Any]]) -> None:
    test_client, _data = client
    identified = read(test_client, "participants", "csv", "&identify=true")
    assert "WORKER0" in set(identified["worker"])
    pilot = read(test_client, "participants", "json", "&mode=debug")
    assert list(pilot["mode"]) == ["debug"]
    everyone = read(test_client, "participants", "csv", "&mode=all")
    assert len(everyone) == 5
    bad = test_client.get("/api/admin/export?table=secrets&format=csv", headers=AUTH)
    assert bad.status_code == 422
    bad = test_client.get("/api/admin/export?table=moves&format=xlsx", headers=AUTH)
    assert bad.status_code == 422


def test_archive_has_every_table_and_the_dictionary(
    client: tuple[TestClient, dict[str, Any]],
) -> None:
    test_client, _data = client
    response = test_client.get("/api/admin/export/archive", headers=AUTH)
    assert response.status_code == 200
    assert response.headers["content-type"] == "application/zip"
    archive = zipfile.ZipFile(io.BytesIO(response.content))
    names = set(archive.namelist())
    for table in TABLES:
        assert {f"{table}.csv", f"{table}.json"} <= names
        frame = pd.read_csv(archive.open(f"{table}.csv"))
        records = json.loads(archive.read(f"{table}.json"))
        assert len(frame) == len(records)
    dictionary = json.loads(archive.read("data_dictionary.json"))
    assert set(dictionary) == set(TABLES)
    for table in TABLES:
        documented = [c["name"] for c in dictionary[table]["columns"]]
        assert documented == list(pd.read_csv(archive.open(f"{table}.csv")).columns)
        assert all(c["description"] for c in dictionary[table]["columns"])
    assert "WORKER0" not in archive.read("participants.csv").decode()
    assert "# Data dictionary" in archive.read("README.md").decode()


# What R makes of a CSV export: its rows, and each column's name and class.
R_READ = """
d <- read.csv(commandArgs(trailingOnly = TRUE)[1], stringsAsFactors = FALSE)
cat(nrow(d), "\\n")
for (n in names(d)) cat(n, class(d[[n]]), "\\n")
"""


@pytest.fixture
def rscript() -> str:
    """R's command-line front end; in CI its absence fails the test (no skip)."""
    found = shutil.which("Rscript")
    if found is None:
        unavailable("Rscript (Debian: r-base-core) to read the exports in R")
    assert found is not None
    return found


def test_each_csv_table_reads_in_r(
    client: tuple[TestClient, dict[str, Any]], tmp_path: Path, rscript: str
) -> None:
    test_client, _ = client
    classes: dict[str, dict[str, str]] = {}
    for table in TABLES:
        response = test_client.get(f"/api/admin/export?table={table}&format=csv", headers=AUTH)
        assert response.status_code == 200
        path = tmp_path / f"{table}.csv"
        path.write_bytes(response.content)
        out = subprocess.run(
            [rscript, "--vanilla", "-e", R_READ, str(path)],
            capture_output=True,
            text=True,
            check=True,
            timeout=60,
        ).stdout.split("\n")
        rows = int(out[0])
        assert rows == len(pd.read_csv(path)), table
        if table in EXPECTED_ROWS:
            assert rows == EXPECTED_ROWS[table], table
        columns = dict(line.split() for line in out[1:] if line.strip())
        # R keeps the documented column names as they are.
        assert list(columns) == [c.name for c in DICTIONARY[table][1]], table
        classes[table] = columns
    # The types a researcher computes with arrive as such.
    assert classes["observations"]["iou"] == "numeric"
    assert classes["observations"]["excluded"] == "logical"
    assert classes["estimates"]["selected"] == "logical"
    assert classes["estimates"]["reachable"] == "logical"
    assert classes["ratings"]["value"] == "integer"
    assert classes["participants"]["duration_minutes"] == "numeric"


# Texts a spreadsheet would run as formulas, each as a participant or a recruiter could send it.
FORMULAS = {
    "hit_id": '=HYPERLINK("http://evil.example/?"&A1,"click")',
    "worker": "+WORKER-FORMULA",
    "exclusion_reason": "@SUM(1+1)*cmd|' /C calc'!A0",
    "gender": "-2+3",
    "feedback": "\t=1+1",
}


@pytest.fixture
def formulas(database_url: str, tmp_path: Path) -> Iterator[tuple[TestClient, dict[str, Any]]]:
    """A participant whose texts start formulas, one with a carriage return, a negative
    number."""
    settings = settings_for(database_url, tmp_path)
    session = session_for(settings)
    stimulus_set = store_bundle(session)
    p = add_participant(
        session, stimulus_set, worker_id=FORMULAS["worker"], gender=FORMULAS["gender"]
    )
    p.hit_id = FORMULAS["hit_id"]
    p.excluded = True
    p.exclusion_reason = FORMULAS["exclusion_reason"]
    demographics = session.scalars(
        select(Demographics).where(Demographics.participant_id == p.id)
    ).one()
    demographics.feedback = FORMULAS["feedback"]
    other = add_participant(session, stimulus_set, worker_id="WPLAIN", gender="\rnote")
    session.add(
        DemoView(participant_id=p.id, robot="A", demo_index=0, duration_ms=-5.5, complete=False)
    )
    session.commit()
    with TestClient(create_app(settings)) as test_client:
        yield test_client, {"p": p.public_id, "other": other.public_id}
    session.close()


def test_csv_cells_never_start_a_formula(formulas: tuple[TestClient, dict[str, Any]]) -> None:
    client, ids = formulas
    people = read(client, "participants", "csv", "&identify=true").set_index("worker")
    assert list(people.index) == [f"'{FORMULAS['worker']}", "WPLAIN"]
    row = people.loc[f"'{FORMULAS['worker']}"]
    assert row["hit_id"] == "'" + FORMULAS["hit_id"]
    assert row["exclusion_reason"] == "'" + FORMULAS["exclusion_reason"]
    assert people.loc["WPLAIN", "hit_id"] == "HIT1"  # text without a formula is as stored
    answers = read(client, "demographics", "csv").set_index("participant_id")
    assert answers.loc[ids["p"], "gender"] == "'-2+3"
    assert answers.loc[ids["p"], "feedback"] == "'\t=1+1"
    # A carriage return inside a text is quoted: the row stays one row.
    assert answers.loc[ids["other"], "gender"] == "'\rnote"
    assert answers["age"].dtype.kind == "i"
    # A negative number stays a number.
    views = read(client, "views", "csv")
    assert views["duration_ms"].dtype == float and views["duration_ms"].min() == -5.5
    # Every CSV cell, of every table and in the archive: none starts a formula.
    archive = zipfile.ZipFile(
        io.BytesIO(client.get("/api/admin/export/archive?identify=true", headers=AUTH).content)
    )
    for table in TABLES:
        text = archive.read(f"{table}.csv").decode()
        for record in csv.reader(io.StringIO(text)):
            for cell in record:
                if cell.startswith(FORMULA_STARTS):
                    assert re.fullmatch(r"-\d+(\.\d+)?", cell), (table, cell)
    assert "has a `'` put before it" in archive.read("README.md").decode()
    # JSON keeps the texts as given.
    records = read(client, "participants", "json", "&identify=true")
    assert FORMULAS["worker"] in set(records["worker"])
    assert FORMULAS["hit_id"] in set(records["hit_id"])
    assert FORMULAS["exclusion_reason"] in set(records["exclusion_reason"])
    given = json.loads(
        client.get("/api/admin/export?table=demographics&format=json", headers=AUTH).text
    )
    assert {r["feedback"] for r in given} >= {FORMULAS["feedback"]}
    assert {r["gender"] for r in given} == {FORMULAS["gender"], "\rnote"}


def test_r_reads_the_formula_guarded_cells(
    formulas: tuple[TestClient, dict[str, Any]], tmp_path: Path, rscript: str
) -> None:
    client, _ids = formulas
    script = """
    args <- commandArgs(trailingOnly = TRUE)
    p <- read.csv(args[1], stringsAsFactors = FALSE)
    v <- read.csv(args[2], stringsAsFactors = FALSE)
    d <- read.csv(args[3], stringsAsFactors = FALSE)
    cat(nrow(p), nrow(d), class(v$duration_ms), min(v$duration_ms), class(d$age), sep = "\n")
    cat(sort(p$worker), gsub("[\r\n]", "<CR>", sort(d$gender)), sep = "\n")
    """
    paths = []
    for table, extra in (("participants", "&identify=true"), ("views", ""), ("demographics", "")):
        response = client.get(f"/api/admin/export?table={table}{extra}", headers=AUTH)
        assert response.status_code == 200
        path = tmp_path / f"{table}.csv"
        path.write_bytes(response.content)
        paths.append(str(path))
    out = subprocess.run(
        [rscript, "--vanilla", "-e", script, *paths],
        capture_output=True,
        text=True,
        check=True,
        timeout=60,
    ).stdout.split("\n")
    assert out[:5] == ["2", "2", "numeric", "-5.5", "integer"]
    assert sorted(out[5:7]) == sorted([f"'{FORMULAS['worker']}", "WPLAIN"])
    # (R reads the quoted carriage return as a line feed.)
    assert sorted(out[7:9]) == sorted(["'-2+3", "'<CR>note"])
