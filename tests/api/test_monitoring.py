"""configs/monitoring/: the Prometheus alert rules and the Grafana dashboard, checked with
promtool (Debian package ``prometheus``) and against the /metrics a real served cell gives."""

from __future__ import annotations

import json
import re
import subprocess
from collections.abc import Iterable
from pathlib import Path

import httpx
import pytest
import yaml

from tests.system_parts import require_program

from .exposition import Sample, parse
from .http_fixtures import ThreadServer, free_loopback_address
from .server_fixtures import ROOT, Cell

MONITORING = ROOT / "configs" / "monitoring"
RULES = MONITORING / "handeye-alerts.yml"
RULE_TESTS = MONITORING / "handeye-alerts.test.yml"
SCRAPE_EXAMPLE = MONITORING / "prometheus-scrape.example.yml"
DASHBOARD = MONITORING / "grafana-dashboard.json"
CELL_ID = "line-2.cell-9"
# served only where an archive is configured (absent here: the test config has none)
ARCHIVE_METRICS = {"handeye_archive_backlog_runs"}
ALERTS = {"HandeyeDriftTranslationOverLimit", "HandeyeDriftRotationOverLimit",
          "HandeyeVerifyOverdue", "HandeyeLastRunFailed", "HandeyeArchiveBacklog",
          "HandeyeScrapeDown"}
# Prometheus's own series about a scrape (no handeye_* series exist when it fails)
SCRAPE_SERIES = re.compile(r"\bup\s*\{([^}]*)\}")
TARGET_LABEL = ("app", "handeye")  # the target label the scrape config sets on handeye targets

SELECTOR = re.compile(r"\b(handeye_[a-z0-9_]+)\b\s*(\{[^}]*\})?")
MATCHER = re.compile(r'([a-zA-Z_][a-zA-Z0-9_]*)\s*(=~|!~|!=|=)\s*"([^"]*)"')
GROUPING = re.compile(r"\b(?:by|without|on|ignoring|group_left|group_right)\s*\(([^)]*)\)")
TEMPLATE_LABEL = re.compile(r"\$labels\.([a-zA-Z_][a-zA-Z0-9_]*)")
GRAFANA_VARIABLES = {"$cell_id": ".+", "$__range": "1h", "$__rate_interval": "5m",
                     "$__interval": "1m"}


@pytest.fixture(scope="module")
def promtool() -> str:
    return require_program("promtool", "prometheus")


def run_promtool(promtool: str, *args: str, stdin: str | None = None,
                 cwd: Path = MONITORING) -> subprocess.CompletedProcess:
    return subprocess.run([promtool, *args], input=stdin, capture_output=True, text=True,
                          cwd=cwd, timeout=120)


def rules() -> list[dict]:
    return [r for g in yaml.safe_load(RULES.read_text())["groups"] for r in g["rules"]]


def dashboard_exprs() -> list[str]:
    doc = json.loads(DASHBOARD.read_text())
    return [t["expr"] for p in doc["panels"] for t in p.get("targets", [])]


def without_grafana_variables(expr: str) -> str:
    for name, value in GRAFANA_VARIABLES.items():
        expr = expr.replace(name, value)
    return expr


# what an expression uses -------------------------------------------------------------


def selectors(expr: str) -> list[tuple[str, list[tuple[str, str, str]]]]:
    """Every ``handeye_*`` metric the expression selects, with its label matchers."""
    return [(m.group(1), MATCHER.findall(m.group(2) or "")) for m in SELECTOR.finditer(expr)]


def grouping_labels(expr: str) -> set[str]:
    return {x.strip() for m in GROUPING.finditer(expr) for x in m.group(1).split(",")
            if x.strip()}


def check_served(expr: str, served: dict[str, list[Sample]],
                 labels_used: Iterable[str] = ()) -> list[str]:
    """What ``expr`` uses that the served exposition lacks (empty: nothing)."""
    problems = []
    found = selectors(expr)
    if not found:
        problems.append(f"{expr!r} selects no handeye metric")
    for name, matchers in found:
        if name in ARCHIVE_METRICS and name not in served:
            continue
        got = served.get(name)
        if not got:
            problems.append(f"{name} is not served")
            continue
        for label in grouping_labels(expr) | set(labels_used) | {"cell_id"}:
            if not all(label in s.labels for s in got):
                problems.append(f"{name} has no label {label!r} on every sample")
        for label, op, value in matchers:
            values = {s.labels.get(label) for s in got}
            if op == "=" and value not in values:
                problems.append(f"{name}{{{label}={value!r}}}: served values {values}")
            if op == "=~":
                wanted = value.split("|") if re.fullmatch(r"[\w|]+", value) else [value]
                for w in wanted:
                    if not any(v is not None and re.fullmatch(w, v) for v in values):
                        problems.append(f"{name}{{{label}=~{w!r}}}: served values {values}")
    return problems


# the rules, by promtool ---------------------------------------------------------------


def test_the_alert_rules_pass_promtool_check_rules(promtool):
    r = run_promtool(promtool, "check", "rules", str(RULES))
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"SUCCESS: {len(ALERTS)} rules found" in r.stdout


def test_the_rules_unit_tests_fire_and_do_not_fire_each_alert(promtool):
    r = run_promtool(promtool, "test", "rules", str(RULE_TESTS))
    assert r.returncode == 0, r.stdout + r.stderr
    checks = [t for case in yaml.safe_load(RULE_TESTS.read_text())["tests"]
              for t in case["alert_rule_test"]]
    fired = {t["alertname"] for t in checks if t["exp_alerts"]}
    quiet = {t["alertname"] for t in checks if not t["exp_alerts"]}
    assert {r["alert"] for r in rules()} == ALERTS == fired == quiet


def test_the_drift_alerts_compare_with_the_exported_thresholds_not_a_number():
    exprs = {r["alert"]: r["expr"] for r in rules()}
    assert exprs["HandeyeDriftTranslationOverLimit"].split() == [
        "handeye_last_drift_mm", ">", "handeye_drift_threshold_mm"]
    assert exprs["HandeyeDriftRotationOverLimit"].split() == [
        "handeye_last_drift_deg", ">", "handeye_drift_threshold_deg"]


def test_the_scrape_alert_finds_handeye_targets_by_their_target_label_not_the_job_name():
    [rule] = [r for r in rules() if r["alert"] == "HandeyeScrapeDown"]
    [matchers] = SCRAPE_SERIES.findall(rule["expr"])
    assert MATCHER.findall(matchers) == [(TARGET_LABEL[0], "=", TARGET_LABEL[1])]
    # the job name is the user's: no rule matches on it
    assert [r["alert"] for r in rules() if re.search(r"\bjob\s*(=~|!~|!=|=)", r["expr"])] == []


def test_the_example_scrape_config_passes_promtool_and_labels_every_target(promtool):
    r = run_promtool(promtool, "check", "config", str(SCRAPE_EXAMPLE))
    assert r.returncode == 0, r.stdout + r.stderr
    jobs = yaml.safe_load(SCRAPE_EXAMPLE.read_text())["scrape_configs"]
    groups = [g for job in jobs for g in job["static_configs"]]
    assert groups and all(g["labels"][TARGET_LABEL[0]] == TARGET_LABEL[1] for g in groups)
    assert not any("cell_id" in g["labels"] for g in groups)  # it would rename the samples'


def test_the_archive_alert_uses_the_archives_gauge():
    [rule] = [r for r in rules() if r["alert"] == "HandeyeArchiveBacklog"]
    assert {name for name, _ in selectors(rule["expr"])} == ARCHIVE_METRICS


# against a real served cell ---------------------------------------------------------


@pytest.fixture(scope="module")
def exposition(tmp_path_factory) -> str:
    """/metrics of a cell served over HTTP (uvicorn) after a calibration, a verify and
    with a verify schedule: every alert's input has a value."""
    tmp = tmp_path_factory.mktemp("monitoring")
    host, port = free_loopback_address()
    cell = Cell(tmp, bind_host=host, cell_id=CELL_ID)
    server = ThreadServer(cell.app, host, port).start()
    try:
        for body in ({}, {"mode": "verify"}):
            r = httpx.post(f"{server.url}/calibrations", json=body, headers=cell.auth)
            assert r.status_code == 202, r.text
            cell.jobs.wait(r.json()["id"], timeout_s=10)
        r = httpx.put(f"{server.url}/schedules/nightly", headers=cell.auth,
                      json={"cron": "0 2 * * *", "mode": "verify"})
        assert r.status_code == 201, r.text
        r = httpx.get(f"{server.url}/metrics", headers=cell.auth)
        assert r.status_code == 200, r.text
        return r.text
    finally:
        server.stop()


@pytest.fixture(scope="module")
def served(exposition) -> dict[str, list[Sample]]:
    out: dict[str, list[Sample]] = {}
    for s in parse(exposition):
        out.setdefault(s.name, []).append(s)
    return out


def test_every_served_sample_carries_the_cell_id(served):
    assert {s.labels.get("cell_id") for got in served.values() for s in got} == {CELL_ID}


def handeye_rules() -> list[dict]:
    """The rules on the service's own metrics (not on Prometheus's scrape series)."""
    return [r for r in rules() if not SCRAPE_SERIES.search(r["expr"])]


def test_every_metric_and_label_the_rules_use_is_served(served):
    problems = []
    for r in handeye_rules():
        used = set(TEMPLATE_LABEL.findall(json.dumps(r.get("annotations", {}))))
        problems += [f"{r['alert']}: {p}" for p in check_served(r["expr"], served, used)]
    assert problems == []


def test_only_the_archive_gauge_is_absent_without_an_archive(served):
    used = {name for r in rules() for name, _ in selectors(r["expr"])}
    assert used - set(served) == ARCHIVE_METRICS


def test_the_served_exposition_passes_promtool_check_metrics(promtool, exposition):
    r = run_promtool(promtool, "check", "metrics", stdin=exposition)
    assert r.returncode == 0, r.stdout + r.stderr
    assert r.stdout.strip() == "" and r.stderr.strip() == ""


# the dashboard ------------------------------------------------------------------------


def test_the_dashboard_is_importable_json_with_a_cell_id_variable():
    doc = json.loads(DASHBOARD.read_text())
    variables = {v["name"]: v for v in doc["templating"]["list"]}
    assert variables["cell_id"]["query"]["query"] == "label_values(handeye_runs_total, cell_id)"
    assert variables["datasource"]["type"] == "datasource"
    assert doc["uid"] and doc["panels"] and doc["id"] is None
    assert len({p["id"] for p in doc["panels"]}) == len(doc["panels"])


def test_every_dashboard_query_filters_and_names_the_cell():
    doc = json.loads(DASHBOARD.read_text())
    for p in doc["panels"]:
        for t in p["targets"]:
            for name, matchers in selectors(t["expr"]):
                assert ("cell_id", "=~", "$cell_id") in matchers, (p["title"], name)
            assert "{{cell_id}}" in t["legendFormat"], p["title"]


def test_the_dashboard_queries_are_promql_promtool_accepts(promtool, tmp_path):
    exprs = [without_grafana_variables(e) for e in dashboard_exprs()]
    doc = {"groups": [{"name": "dashboard", "rules": [
        {"record": f"dashboard_query_{i}", "expr": e} for i, e in enumerate(exprs)]}]}
    path = tmp_path / "dashboard-queries.yml"
    path.write_text(yaml.safe_dump(doc))
    r = run_promtool(promtool, "check", "rules", str(path), cwd=tmp_path)
    assert r.returncode == 0, r.stdout + r.stderr


def test_every_metric_and_label_the_dashboard_uses_is_served(served):
    problems = []
    for e in dashboard_exprs():
        problems += check_served(without_grafana_variables(e), served)
    assert problems == []


def test_the_dashboard_shows_every_alerts_inputs():
    shown = {name for e in dashboard_exprs() for name, _ in selectors(e)}
    used = {name for r in rules() for name, _ in selectors(r["expr"])}
    assert used <= shown
