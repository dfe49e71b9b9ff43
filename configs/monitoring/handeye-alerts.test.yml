# promtool unit tests of handeye-alerts.yml: `promtool test rules handeye-alerts.test.yml`.
# Each alert fires where it should and stays quiet where it should not; two cells
# ("a", "b") show that each is judged against its own exported limits.
rule_files:
  - handeye-alerts.yml
evaluation_interval: 1m

tests:
  - name: drift over the cell's own exported threshold fires, drift under it does not
    interval: 1m
    input_series:
      - series: 'handeye_last_drift_mm{cell_id="a",job="handeye",instance="a:8000"}'
        values: '0.5 0.5 1.5 1.5 0.2'
      - series: 'handeye_drift_threshold_mm{cell_id="a",job="handeye",instance="a:8000"}'
        values: '1x4'
      # cell b allows 2 mm: 1.5 mm is within its limit
      - series: 'handeye_last_drift_mm{cell_id="b",job="handeye",instance="b:8000"}'
        values: '1.5x4'
      - series: 'handeye_drift_threshold_mm{cell_id="b",job="handeye",instance="b:8000"}'
        values: '2x4'
      - series: 'handeye_last_drift_deg{cell_id="a",job="handeye",instance="a:8000"}'
        values: '0.05 0.2 0.2 0.05 0.05'
      - series: 'handeye_drift_threshold_deg{cell_id="a",job="handeye",instance="a:8000"}'
        values: '0.1x4'
    alert_rule_test:
      - eval_time: 1m
        alertname: HandeyeDriftTranslationOverLimit
        exp_alerts: []
      - eval_time: 2m
        alertname: HandeyeDriftTranslationOverLimit
        exp_alerts:
          - exp_labels:
              severity: critical
              cell_id: a
              job: handeye
              instance: a:8000
            exp_annotations:
              summary: "cell a: translation drift 1.5 mm over the limit"
              description: "The last verify run of cell a measured a translation drift of the active camera transform of 1.5 mm, above api.verify.drift_threshold_mm. Recalibrate (POST /calibrations) and activate the result; the alert clears when a verify after that activation is within the limit."
      - eval_time: 4m
        alertname: HandeyeDriftTranslationOverLimit
        exp_alerts: []
      - eval_time: 0m
        alertname: HandeyeDriftRotationOverLimit
        exp_alerts: []
      - eval_time: 1m
        alertname: HandeyeDriftRotationOverLimit
        exp_alerts:
          - exp_labels:
              severity: critical
              cell_id: a
              job: handeye
              instance: a:8000
            exp_annotations:
              summary: "cell a: rotation drift 0.2 deg over the limit"
              description: "The last verify run of cell a measured a rotation drift of the active camera transform of 0.2 deg, above api.verify.drift_threshold_deg. Recalibrate (POST /calibrations) and activate the result; the alert clears when a verify after that activation is within the limit."
      - eval_time: 3m
        alertname: HandeyeDriftRotationOverLimit
        exp_alerts: []

  - name: a verify schedule overdue by more than an hour fires, a recalibrate one does not
    interval: 1m
    input_series:
      # due at 0m, never started: 60 s more overdue every minute; started at 70m
      - series: 'handeye_schedule_overdue_seconds{cell_id="a",job="handeye",instance="a:8000",schedule="nightly",mode="verify"}'
        values: '0+60x70 0x5'
      - series: 'handeye_schedule_overdue_seconds{cell_id="a",job="handeye",instance="a:8000",schedule="weekly",mode="recalibrate"}'
        values: '0+60x75'
    alert_rule_test:
      - eval_time: 60m
        alertname: HandeyeVerifyOverdue
        exp_alerts: []
      - eval_time: 61m
        alertname: HandeyeVerifyOverdue
        exp_alerts:
          - exp_labels:
              severity: warning
              cell_id: a
              job: handeye
              instance: a:8000
              schedule: nightly
              mode: verify
            exp_annotations:
              summary: "cell a: verify schedule nightly overdue"
              description: "Schedule nightly of cell a came due 1h 1m 0s ago and has not started a verify run since. GET /schedules/nightly/history says why (queued behind a job, skipped)."
      - eval_time: 72m
        alertname: HandeyeVerifyOverdue
        exp_alerts: []

  - name: the last calibrate or verify run failed fires until one ends otherwise
    interval: 1m
    input_series:
      - series: 'handeye_last_run_failed{cell_id="a",job="handeye",instance="a:8000",mode="verify"}'
        values: '0 1 1 0'
      - series: 'handeye_last_run_failed{cell_id="a",job="handeye",instance="a:8000",mode="calibrate"}'
        values: '0x3'
      # a failed dry run is the operator's, at the HMI: no alert
      - series: 'handeye_last_run_failed{cell_id="a",job="handeye",instance="a:8000",mode="dry_run"}'
        values: '1x3'
    alert_rule_test:
      - eval_time: 0m
        alertname: HandeyeLastRunFailed
        exp_alerts: []
      - eval_time: 2m
        alertname: HandeyeLastRunFailed
        exp_alerts:
          - exp_labels:
              severity: warning
              cell_id: a
              job: handeye
              instance: a:8000
              mode: verify
            exp_annotations:
              summary: "cell a: the last verify run failed"
              description: "The newest verify run of cell a ended in state failed (GET /calibrations?limit=1 has its error). The alert clears when a verify run ends otherwise."
      - eval_time: 3m
        alertname: HandeyeLastRunFailed
        exp_alerts: []

  - name: an archive backlog that stays an hour fires, one that drains does not
    interval: 1m
    input_series:
      - series: 'handeye_archive_backlog_runs{cell_id="a",job="handeye",instance="a:8000"}'
        values: '0 2x70'
      # cell b's backlog empties at 30m: the hour starts again
      - series: 'handeye_archive_backlog_runs{cell_id="b",job="handeye",instance="b:8000"}'
        values: '0 2x29 0 3x40'
      # cell c has no archive: no series, no alert
    alert_rule_test:
      - eval_time: 60m
        alertname: HandeyeArchiveBacklog
        exp_alerts: []
      - eval_time: 61m
        alertname: HandeyeArchiveBacklog
        exp_alerts:
          - exp_labels:
              severity: warning
              cell_id: a
              job: handeye
              instance: a:8000
            exp_annotations:
              summary: "cell a: 2 runs not archived for 1 h"
              description: "Cell a has had runs waiting for upload to the archive for an hour (2 now). Check the archive's credentials and reachability in the service's log."

  - name: a handeye target down for 5 minutes fires whatever its job is named; other targets do not
    interval: 1m
    input_series:
      # a cell under the user's job name: down from 1m, back at 9m
      - series: 'up{app="handeye",job="robot-cells",instance="a:8000"}'
        values: '1 0x7 1 1'
      # another name for the job: down for good from 2m
      - series: 'up{app="handeye",job="line-2",instance="b:8000"}'
        values: '1 1 0x8'
      # down for 3 minutes only: no alert
      - series: 'up{app="handeye",job="robot-cells",instance="c:8000"}'
        values: '1 0 0 0 1x6'
      # not a handeye target (no app="handeye"): never, however long it is down
      - series: 'up{job="node",instance="n:9100"}'
        values: '0x9'
    alert_rule_test:
      - eval_time: 5m
        alertname: HandeyeScrapeDown
        exp_alerts: []
      - eval_time: 6m
        alertname: HandeyeScrapeDown
        exp_alerts:
          - exp_labels:
              severity: critical
              app: handeye
              job: robot-cells
              instance: a:8000
            exp_annotations:
              summary: "handeye target a:8000 (job robot-cells) is down"
              description: "Prometheus has not scraped the handeye service at a:8000 (scrape job robot-cells) for 5 minutes, so none of its other alerts can fire. Check that the service runs and answers GET /metrics from Prometheus's host, and the scrape's token where reads need one (the target page of Prometheus shows the scrape's error)."
      - eval_time: 9m
        alertname: HandeyeScrapeDown
        exp_alerts:
          - exp_labels:
              severity: critical
              app: handeye
              job: line-2
              instance: b:8000
            exp_annotations:
              summary: "handeye target b:8000 (job line-2) is down"
              description: "Prometheus has not scraped the handeye service at b:8000 (scrape job line-2) for 5 minutes, so none of its other alerts can fire. Check that the service runs and answers GET /metrics from Prometheus's host, and the scrape's token where reads need one (the target page of Prometheus shows the scrape's error)."
