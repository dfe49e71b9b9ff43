# Prometheus alert rules for handeye cells (docs/operations.md, "Monitoring and alerts").
#
# Load with `rule_files: [handeye-alerts.yml]` and scrape each cell's /metrics. Every
# sample carries `cell_id` (the config's cell.id, "default" when unset), so each alert
# names its cell. The limits come from the service itself where it has them: the drift
# thresholds are the config's api.verify.drift_threshold_mm / _deg, exported as gauges.
# The only numbers here are alerting policy: how late a verify may start (1 h), how
# long the archive may keep a backlog (1 h) and how long a cell may go unscraped (5 min).
# A cell that cannot be scraped has no handeye_* series at all, so HandeyeScrapeDown reads
# Prometheus's own `up`: it finds handeye's targets by the target label app="handeye" that
# their scrape config sets (prometheus-scrape.example.yml), whatever the job is named. The
# unit tests beside this file
# (handeye-alerts.test.yml) fire and do not fire each alert: `promtool test rules`.
groups:
  - name: handeye
    rules:
      - alert: HandeyeDriftTranslationOverLimit
        # the last verify of the active transform measured more drift than the config allows
        expr: handeye_last_drift_mm > handeye_drift_threshold_mm
        labels:
          severity: critical
        annotations:
          summary: "cell {{ $labels.cell_id }}: translation drift {{ $value }} mm over the limit"
          description: >-
            The last verify run of cell {{ $labels.cell_id }} measured a translation drift
            of the active camera transform of {{ $value }} mm, above
            api.verify.drift_threshold_mm. Recalibrate (POST /calibrations) and activate
            the result; the alert clears when a verify after that activation is within
            the limit.
      - alert: HandeyeDriftRotationOverLimit
        expr: handeye_last_drift_deg > handeye_drift_threshold_deg
        labels:
          severity: critical
        annotations:
          summary: "cell {{ $labels.cell_id }}: rotation drift {{ $value }} deg over the limit"
          description: >-
            The last verify run of cell {{ $labels.cell_id }} measured a rotation drift
            of the active camera transform of {{ $value }} deg, above
            api.verify.drift_threshold_deg. Recalibrate (POST /calibrations) and activate
            the result; the alert clears when a verify after that activation is within
            the limit.
      - alert: HandeyeVerifyOverdue
        # a scheduled verify came due more than an hour ago and has not started since
        # (the robot stayed busy, nothing was active to verify, the service was down)
        expr: handeye_schedule_overdue_seconds{mode="verify"} > 3600
        labels:
          severity: warning
        annotations:
          summary: "cell {{ $labels.cell_id }}: verify schedule {{ $labels.schedule }} overdue"
          description: >-
            Schedule {{ $labels.schedule }} of cell {{ $labels.cell_id }} came due
            {{ $value | humanizeDuration }} ago and has not started a verify run since.
            GET /schedules/{{ $labels.schedule }}/history says why (queued behind a job,
            skipped).
      - alert: HandeyeLastRunFailed
        # the newest ended calibrate or verify run ended in state failed
        expr: handeye_last_run_failed{mode=~"calibrate|verify"} == 1
        labels:
          severity: warning
        annotations:
          summary: "cell {{ $labels.cell_id }}: the last {{ $labels.mode }} run failed"
          description: >-
            The newest {{ $labels.mode }} run of cell {{ $labels.cell_id }} ended in
            state failed (GET /calibrations?limit=1 has its error). The alert clears when
            a {{ $labels.mode }} run ends otherwise.
      - alert: HandeyeArchiveBacklog
        # runs have waited for upload to the archive for a whole hour (absent: no archive)
        expr: handeye_archive_backlog_runs > 0
        for: 1h
        labels:
          severity: warning
        annotations:
          summary: "cell {{ $labels.cell_id }}: {{ $value }} runs not archived for 1 h"
          description: >-
            Cell {{ $labels.cell_id }} has had runs waiting for upload to the archive for
            an hour ({{ $value }} now). Check the archive's credentials and reachability
            in the service's log.
      - alert: HandeyeScrapeDown
        # Prometheus has not scraped a handeye target for 5 minutes: the service is down
        # or unreachable, or refuses the scrape (a wrong token). Any job name: the targets
        # carry app="handeye" from their scrape config; `up` has no cell_id, so the alert
        # names the target (instance) and its job
        expr: up{app="handeye"} == 0
        for: 5m
        labels:
          severity: critical
        annotations:
          summary: "handeye target {{ $labels.instance }} (job {{ $labels.job }}) is down"
          description: >-
            Prometheus has not scraped the handeye service at {{ $labels.instance }}
            (scrape job {{ $labels.job }}) for 5 minutes, so none of its other alerts can
            fire. Check that the service runs and answers GET /metrics from Prometheus's
            host, and the scrape's token where reads need one (the target page of
            Prometheus shows the scrape's error).
