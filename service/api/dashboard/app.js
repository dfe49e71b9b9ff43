// The handeye dashboard: plain JavaScript against the service's own REST API.
// The token and the requests that carry it: token.js (loaded first, shared with the fleet page).
"use strict";

const $ = (id) => document.getElementById(id);
const FRAME_PERIOD_MS = 100;
let health = null;
let currentJob = null;
let following = null;
let previousTransform = null;
let framePoll = null;
let lastFrameSeq = null;
let frameTimes = [];
let lastFrameAt = 0;
let poseTimes = [];
let robotChecked = null;  // the robot pill from the last cell check: {text, kind, at}
let reachable = true;     // the last request reached the service
let lostJob = null;       // the job whose event stream broke when the service went away
let endSeen = null;       // the job whose stream delivered its `end` event
let archiveShown = null;  // {id, state}: the ended job whose run log the run view shows
let backlogSeen = null;   // the archive backlog the history was last drawn with
let historyPending = false;  // a row of the history shows a log waiting for its upload

function showMessage(text, kind = "") {
  const m = $("message");
  m.textContent = text;
  m.className = "message " + kind;
  m.hidden = !text;
}

function pill(id, text, kind) {
  const p = $(id);
  p.textContent = text;
  p.className = "pill " + (kind || "");
}

function age(iso) {
  if (!iso) return "";
  const s = (Date.now() - Date.parse(iso)) / 1000;
  if (s < 120) return `${Math.round(s)} s`;
  if (s < 7200) return `${Math.round(s / 60)} min`;
  if (s < 172800) return `${Math.round(s / 3600)} h`;
  return `${Math.round(s / 86400)} days`;
}

// --- status ----------------------------------------------------------------

async function refreshStatus() {
  try {
    health = await apiJson("/health");
    if (health.status === "store_down") pill("st-service", `service ${health.version}: job store unreachable`, "bad");
    else pill("st-service", `service ${health.version}`, "ok");
    showBacklog(health.archive);
    if (health.robot_busy) pill("st-robot", "robot: running a job", "warn");
    else if (robotChecked) pill("st-robot", `${robotChecked.text} · idle (checked ${age(robotChecked.at)} ago)`, robotChecked.kind);
    else pill("st-robot", "robot: idle (not checked yet)", "");
    showQueued(health.queued_runs || []);
    if (!reachable) await reconnected();
    if (health.running_job_id && !currentJob) followJob(health.running_job_id);
  } catch (e) {
    if (isNetworkError(e)) { unreachable(); return; }
    pill("st-service", "service unreachable", "bad");
  }
  const live = Date.now() - lastFrameAt < 3000;
  pill("st-camera", live ? "camera: live" : (currentJob ? "camera: waiting" : "camera: idle"), live ? "ok" : "");
  // /health says whether a transform is active: /transform is asked only then (it is a 404
  // before the first calibration, which the browser would log as a failed request)
  const t = health && health.has_active_transform ? await fetchTransform() : null;
  if (t) {
    pill("st-transform", `transform: ${t.name || "active"}, ${age(t.calibrated_at)} old` + (t.drift_flagged ? ", drift!" : ""), t.drift_flagged ? "bad" : "ok");
  } else if (health && !health.has_active_transform) {
    pill("st-transform", "transform: none yet", "warn");
  }
  const sr = await api("/schedules");
  if (sr.ok) {
    const all = await sr.json();
    const list = all.filter((s) => s.enabled && s.next_run_at).sort((a, b) => a.next_run_at.localeCompare(b.next_run_at));
    pill("st-schedule", list.length ? `next: ${list[0].name} ${new Date(list[0].next_run_at).toLocaleString()}` : "no schedule", "");
    updateScheduleTimes(all);
  }
}

async function fetchTransform() {
  const tr = await api("/transform");
  return tr.ok ? await tr.json() : null;
}

async function activeTransform() {
  // the active transform (GET /transform), or null when none is active; asked only when
  // /health says one is, so a cell without one logs no failed request
  health = await apiJson("/health");
  return health.has_active_transform ? fetchTransform() : null;
}

// --- the run logs in the archive (archive.url) ----------------------------------

// what a job's archive record says: {state, kind, short (the history), text (the run view)}
function archiveState(a) {
  if (!a) return null;
  const where = a.url || a.key;
  if (a.state === "uploaded") {
    return { state: a.state, kind: "ok", short: `archived · ${a.key}`,
             text: `run log archived as ${where}` + (a.local_removed ? " (the local copy was removed)" : "") };
  }
  if (a.state === "pending") {
    const tries = a.attempts ? `${a.attempts} failed ${a.attempts === 1 ? "attempt" : "attempts"}: ${operatorText(a.error)}` : "";
    return { state: a.state, kind: "warn", short: "upload pending" + (a.attempts ? ` (${a.attempts} failed)` : ""),
             text: `run log waits for its upload to ${where}` + (tries ? ` (${tries}; retried with backoff)` : "") };
  }
  const why = operatorText(a.error) || a.state;
  return { state: a.state, kind: "bad", short: `upload ${a.state}`, text: `run log not archived: ${why}` };
}

function showArchive(job) {
  // the ended job's run log: archived (its key), waiting for the upload, or not archived
  const box = $("run-archive");
  const s = archiveState(job && job.archive);
  archiveShown = s ? { id: job.id, state: s.state } : null;
  box.hidden = !s;
  if (!s) return;
  box.textContent = s.text;
  box.className = "run-archive " + s.kind;
  box.dataset.archive = s.state;
}

async function showBacklog(archive) {
  // the header's archive pill; while a log shown waits for its upload, or when the backlog
  // changed, the history and the run view are read again
  $("st-archive").hidden = !archive;
  if (!archive) return;
  const n = archive.backlog_runs;
  if (n === null) pill("st-archive", "archive: backlog unknown (the job store cannot be read)", "bad");
  else if (n === 0) pill("st-archive", "archive: every run log uploaded", "ok");
  else pill("st-archive", `archive: ${n} run ${n === 1 ? "log waits" : "logs wait"} for upload`, "warn");
  $("st-archive").dataset.backlog = n === null ? "" : String(n);
  if (n !== backlogSeen || historyPending) refreshHistory();
  backlogSeen = n;
  if (archiveShown && archiveShown.state === "pending" && !currentJob) {
    try { showArchive(await apiJson(`/calibrations/${archiveShown.id}`)); } catch (e) { /* next time */ }
  }
}

// --- the service going away and coming back ----------------------------------

function isNetworkError(e) {
  // fetch() rejects with a TypeError when no answer came (service down, connection reset)
  return e instanceof TypeError;
}

function unreachable() {
  reachable = false;
  pill("st-service", "service unreachable", "bad");
  pill("st-robot", "robot: unknown (the service is unreachable)", "bad");
  showMessage("the service does not answer: retrying every 3 s; what is shown may be out of date", "bad");
}

async function reconnected() {
  // back after a restart: say so, pick up the job that was followed, refresh every list
  reachable = true;
  showMessage("the service answers again", "ok");
  const id = lostJob;
  lostJob = null;
  if (id) {
    try {
      const job = await apiJson(`/calibrations/${id}`);
      if (["queued", "running", "awaiting_approval"].includes(job.state)) followJob(id);
      else await finishJob(id);
    } catch (e) { /* the job is gone with its database: nothing to show */ }
  }
  refreshHistory();
  refreshDrift();
  refreshSchedules();
}

function streamLost(id) {
  // the event stream broke without its `end`: the service went away mid-job
  stopFrames();
  following = null;
  currentJob = null;
  lostJob = id;
  $("btn-cancel").hidden = true;
  $("btn-approve").hidden = true;
  $("btn-calibrate").disabled = false;
  $("btn-verify").disabled = false;
  unreachable();
}

// --- what waits, and what runs now -----------------------------------------------

function showQueued(queued) {
  const box = $("queued");
  box.hidden = !queued.length;
  box.textContent = queued.length ? "waiting for the robot: " + queued.map((q) =>
    `schedule ${q.schedule} (${q.mode}, due ${new Date(q.due_at).toLocaleTimeString()})`).join(", ") +
    (currentJob ? " — starts as soon as this job ends" : " — starts now") : "";
}

function triggerText(trigger) {
  if (!trigger || trigger === "manual" || trigger === "api") return "manual";
  if (trigger.startsWith("schedule:")) return `schedule ${trigger.slice(9)}`;
  if (trigger.startsWith("drift:")) return `recalibration after the drift of verify ${trigger.slice(6, 14)}`;
  return trigger;
}

function resetRunView(job) {
  // a new job: nothing of the previous one stays on screen
  $("plan-box").hidden = true;
  $("plan-preview").removeAttribute("src");
  $("plan-info").hidden = true;
  $("plan-info").textContent = "";
  $("plan-kinematics").hidden = true;
  $("plan-kinematics").innerHTML = "";
  $("result").hidden = true;
  $("progress").hidden = true;
  $("pr-step").textContent = "–";
  $("pr-pose").textContent = "";
  $("pr-left").textContent = "";
  $("pr-bar").style.width = "0";
  $("live").hidden = true;
  $("live-empty").hidden = false;
  $("live-label").textContent = "no frames yet";
  showMessage("");
  showArchive(null);
  const info = $("job-info");
  info.hidden = !job;
  if (job) {
    info.dataset.trigger = job.trigger;
    info.textContent = `job ${job.id.slice(0, 8)} · ${job.mode} · started by: ${triggerText(job.trigger)}`;
  }
}

function showPlan(d) {
  // the plan the job runs (from its `planned` step event), on the result's basis
  const p = d.predicted;
  if (!p) return;
  const s = p.statistical, a = p.including_robot_accuracy;
  $("plan-info").hidden = false;
  $("plan-info").textContent = `the plan: ${d.n_poses} poses; predicted statistical 1-sigma ` +
    `${s.translation_mm_1sigma.toFixed(3)} mm, ${s.rotation_deg_1sigma.toFixed(4)} deg; ` +
    `including the arm's declared accuracy ${a.translation_mm_1sigma.toFixed(3)} mm, ${a.rotation_deg_1sigma.toFixed(4)} deg`;
  showPlanKinematics(d.kinematics);
}

function planKinematicsLines(k) {
  // a plan made for the kinematic error model (the planned event's data.kinematics): the
  // same words as `handeye plan` and the report (service.touch_error.planned_touch_error_lines)
  const t = k.touch_error_mm_1sigma, on = t.model_on, off = t.model_off;
  const needed = k.needed_poses === undefined || k.needed_poses === null ? "more than looked at" : `${k.needed_poses}`;
  return [`predicted touch error 1-sigma over the task volume (${on.task_poses} poses): ` +
            `model on RMS ${on.rms_mm.toFixed(2)} mm, max ${on.max_mm.toFixed(2)} mm; ` +
            `model off RMS ${off.rms_mm.toFixed(2)} mm, max ${off.max_mm.toFixed(2)} mm`,
          `poses the model needs: ${needed} (${k.needed_rule || ""})`];
}

function showPlanKinematics(k) {
  const box = $("plan-kinematics");
  box.innerHTML = "";
  box.hidden = !(k && k.touch_error_mm_1sigma);
  if (box.hidden) return;
  for (const line of planKinematicsLines(k)) {
    const li = document.createElement("li");
    li.textContent = line;
    box.appendChild(li);
  }
}

function operatorText(text) {
  // the event log and the banner are for the operator: no API instructions, no server paths
  return (text || "")
    .replace(/\s*\([^()]*\b(?:POST|GET|PUT|DELETE) \/[^()]*\)/g, "")
    .replace(/:?\s*\b(?:POST|GET|PUT|DELETE) \/\S+/g, "")
    .replace(/\s*\([^()]*(?:^|[\s(])\/[\w.\-]+\/[^()]*\)/g, "")
    .replace(/(^|\s)\/[\w.\-]+(?:\/[\w.\-]+)+/g, "$1(a file on the service's computer)");
}

function endBanner(job) {
  const error = operatorText(job.error);
  if (!error) return `job ${job.state}`;
  return error.startsWith(job.state) ? error : `job ${job.state}: ${error}`;
}

// --- a run -----------------------------------------------------------------

async function start(mode) {
  if (health && health.auth_required && !token && !askToken()) return;
  try {
    previousTransform = await activeTransform();
    const body = { mode };
    if ($("opt-confirm").checked) body.confirm = true;
    const r = await apiJson("/calibrations", { method: "POST", body });
    showMessage(`${mode} started`, "ok");
    followJob(r.id);
  } catch (e) {
    showMessage(`could not start: ${e.message}`, "bad");
  }
}

function logEvent(kind, message, level, tS) {
  // the event's own time (t_s, unix seconds): a replayed event keeps the time it happened
  const li = document.createElement("li");
  const at = typeof tS === "number" ? new Date(tS * 1000) : new Date();
  li.dataset.t = at.toISOString();
  li.textContent = `${at.toLocaleTimeString()}  ${kind}: ${operatorText(message)}`;
  if (level) li.className = level;
  const ol = $("events");
  ol.appendChild(li);
  while (ol.children.length > 300) ol.removeChild(ol.firstChild);
  ol.scrollTop = ol.scrollHeight;
}

function setProgress(step, pose, n) {
  $("progress").hidden = false;
  if (step) $("pr-step").textContent = step;
  if (pose && n) {
    $("pr-pose").textContent = `pose ${pose} of ${n}`;
    $("pr-bar").style.width = `${Math.min(100, (100 * pose) / n)}%`;
    poseTimes.push([Date.now(), pose]);
    if (poseTimes.length >= 2) {
      const [t0, p0] = poseTimes[0];
      const rate = (Date.now() - t0) / Math.max(1, pose - p0);
      const left = Math.max(0, (n - pose) * rate / 1000);
      $("pr-left").textContent = `· about ${Math.round(left)} s left`;
    }
  }
}

async function followJob(id) {
  if (following === id) return;
  following = id;
  currentJob = id;
  poseTimes = [];
  $("events").innerHTML = "";
  let job = null;
  try { job = await apiJson(`/calibrations/${id}`); } catch (e) { job = null; }
  resetRunView(job);
  refreshSchedules();
  $("btn-cancel").hidden = false;
  $("btn-calibrate").disabled = true;
  $("btn-verify").disabled = true;
  startFrames(id);
  try {
    const resp = await api(`/calibrations/${id}/events`);
    const reader = resp.body.getReader();
    const decoder = new TextDecoder();
    let buffer = "";
    for (;;) {
      const { value, done } = await reader.read();
      if (done) break;
      buffer += decoder.decode(value, { stream: true });
      let cut;
      while ((cut = buffer.indexOf("\n\n")) >= 0) {
        const block = buffer.slice(0, cut);
        buffer = buffer.slice(cut + 2);
        const ev = parseSse(block);
        if (ev) await onEvent(id, ev);
      }
    }
  } catch (e) {
    if (!isNetworkError(e)) logEvent("error", `event stream: ${e.message}`, "error");
  }
  if (endSeen === id) await finishJob(id);
  else streamLost(id);
}

function parseSse(block) {
  let kind = "message";
  const data = [];
  for (const line of block.split("\n")) {
    if (line.startsWith("event:")) kind = line.slice(6).trim();
    else if (line.startsWith("data:")) data.push(line.slice(5).trim());
  }
  if (!data.length) return null;
  try { return { kind, data: JSON.parse(data.join("\n")) }; } catch (e) { return null; }
}

async function onEvent(id, ev) {
  const d = ev.data.data || {};
  if (ev.kind === "end") {
    endSeen = id;
    logEvent("end", `job ${ev.data.state}` + (ev.data.error ? `: ${ev.data.error}` : ""), ev.data.state === "succeeded" ? "" : "error");
    return;
  }
  logEvent(ev.kind, ev.data.message || "", d.level || (ev.kind === "error" ? "error" : ""), ev.data.t_s);
  setProgress(d.step, d.pose, d.n_poses);
  if (d.predicted) showPlan(d);
  if (ev.kind === "awaiting_approval") {
    await checkApproval(id);
  } else if (d.approved && approval && d.approved === approval.stage) {
    approvalEnded(approval.mine ? "" : `${STAGE_NAMES[d.approved] || d.approved} approved by another client`);
  }
}

// --- approval, stage by stage ------------------------------------------------
// approval: the stage this page shows, {stage, deadline (ms), mine: this page approved it}

const STAGE_NAMES = { home: "the move home", bootstrap: "the first moves (home and bootstrap)", plan: "the plan" };
let approval = null;
let countdown = null;

async function checkApproval(id) {
  const job = await apiJson(`/calibrations/${id}`);
  const a = job.approval;
  if (job.state !== "awaiting_approval" || !a) return;
  if (approval && approval.stage === a.stage) return;
  approval = { stage: a.stage, deadline: Date.parse(a.deadline_at), mine: false };
  showApproval(a);
  $("btn-approve").textContent = a.stage === "plan" ? "Approve plan" : "Approve first moves";
  $("btn-approve").hidden = false;
  showMessage(a.stage === "plan" ? "the plan is ready: review the planned views, then approve or stop"
    : "nothing has moved yet: review the first moves, then approve or stop", "");
  startCountdown();
  if (a.stage === "plan" && a.has_preview) {
    const img = await api(`/calibrations/${id}/plan/preview.png`);
    if (img.ok) {
      $("plan-preview").src = URL.createObjectURL(await img.blob());
      $("plan-box").hidden = false;
    }
  }
}

function showApproval(a) {
  $("approval").hidden = false;
  $("ap-stage").textContent = `approve ${STAGE_NAMES[a.stage] || a.stage}`;
  $("ap-summary").textContent = a.summary || "";
  const body = $("ap-joints").querySelector("tbody");
  body.innerHTML = "";
  const home = (a.details || {}).home;
  $("ap-joints").hidden = !home || home.at_home;
  if (home && !home.at_home) {
    home.change_deg.forEach((dq, k) => {
      const tr = document.createElement("tr");
      for (const v of [`joint ${k + 1}`, home.joints_from_deg[k].toFixed(1), home.joints_to_deg[k].toFixed(1), (dq >= 0 ? "+" : "") + dq.toFixed(1)]) {
        const td = document.createElement("td");
        td.textContent = v;
        tr.appendChild(td);
      }
      body.appendChild(tr);
    });
  }
  const b = (a.details || {}).bootstrap;
  $("ap-bootstrap").textContent = b ? `bootstrap: ${b.n_moves} small moves about home (rotations of ${b.rotation_deg} deg, translations of ${(1000 * b.translation_m).toFixed(0)} mm; every joint within ${b.max_joint_change_deg.toFixed(1)} deg of home), then back home` : "";
  $("ap-home").textContent = home ? (home.at_home ? "the arm stands at home: no move home" : `move home: max joint travel ${home.max_travel_deg.toFixed(1)} deg`) : "";
}

function startCountdown() {
  stopCountdown();
  const tick = () => {
    if (!approval) return;
    const left = Math.max(0, Math.round((approval.deadline - Date.now()) / 1000));
    const m = Math.floor(left / 60), sec = String(left % 60).padStart(2, "0");
    $("ap-countdown").textContent = `${m}:${sec} left to approve (run.approval_timeout_s), then the job is cancelled`;
  };
  tick();
  countdown = setInterval(tick, 1000);
}

function stopCountdown() {
  if (countdown) clearInterval(countdown);
  countdown = null;
}

function approvalEnded(message) {
  stopCountdown();
  approval = null;
  $("btn-approve").hidden = true;
  $("approval").hidden = true;
  if (message) showMessage(message, "");
}

async function approveStage() {
  if (!currentJob || !approval) return;
  const shown = approval;
  shown.mine = true;  // the stream may tell of the approval before the answer comes
  try {
    await apiJson(`/calibrations/${currentJob}/approve`, { method: "POST", body: { stage: shown.stage } });
    if (approval === shown) approvalEnded("");
    showMessage(shown.stage === "plan" ? "plan approved: the arm moves now" : "first moves approved: the arm moves home and makes the bootstrap", "ok");
  } catch (e) {
    shown.mine = false;
    // a 409: this stage no longer waits; another client approved it when the job goes on
    let job = null;
    try { job = await apiJson(`/calibrations/${currentJob}`); } catch (e2) { job = null; }
    const goesOn = job && (job.state === "running" || (job.state === "awaiting_approval" && job.approval && job.approval.stage !== shown.stage));
    if (goesOn) {
      if (approval === shown) approvalEnded(`${STAGE_NAMES[shown.stage] || shown.stage} approved by another client`);
      else showMessage(`${STAGE_NAMES[shown.stage] || shown.stage} approved by another client`, "");
      if (job.state === "awaiting_approval") await checkApproval(currentJob);
    } else {
      approvalEnded("");
      showMessage(job ? `job ${job.state}` + (job.error ? `: ${job.error}` : "") : e.message, "bad");
    }
  }
}

function openSheet() {
  const src = $("plan-preview").src;
  if (!src) return;
  $("sheet-full-img").src = src;
  $("sheet-full").hidden = false;
}

function closeSheet() {
  $("sheet-full").hidden = true;
}

function startFrames(id) {
  stopFrames();
  lastFrameSeq = null;
  framePoll = setInterval(async () => {
    try {
      const r = await api(`/calibrations/${id}/frame.jpg`);
      if (r.status !== 200) return;
      const seq = r.headers.get("X-Frame-Seq");
      if (seq === lastFrameSeq) return;
      lastFrameSeq = seq;
      const url = URL.createObjectURL(await r.blob());
      const img = $("live");
      const old = img.src;
      img.src = url;
      img.hidden = false;
      $("live-empty").hidden = true;
      if (old && old.startsWith("blob:")) URL.revokeObjectURL(old);
      img.dataset.seq = seq;
      const now = Date.now();
      lastFrameAt = now;
      frameTimes.push(now);
      frameTimes = frameTimes.filter((t) => now - t < 2000);
      $("live-fps").textContent = (frameTimes.length / 2).toFixed(1);
      $("live-label").textContent = `${r.headers.get("X-Frame-Label") || ""}, ${r.headers.get("X-Frame-Corners") || 0} corners`;
    } catch (e) { /* the next poll tries again */ }
  }, FRAME_PERIOD_MS);
}

function stopFrames() {
  if (framePoll) clearInterval(framePoll);
  framePoll = null;
}

async function finishJob(id) {
  stopFrames();
  approvalEnded("");
  following = null;
  currentJob = null;
  $("btn-cancel").hidden = true;
  $("btn-approve").hidden = true;
  $("btn-calibrate").disabled = false;
  $("btn-verify").disabled = false;
  try {
    const job = await apiJson(`/calibrations/${id}`);
    showMessage(endBanner(job), job.state === "succeeded" ? "ok" : "bad");
    showArchive(job);
    if (job.result && job.result.setup) showResult(job);
  } catch (e) {
    if (isNetworkError(e)) { lostJob = id; unreachable(); return; }
    showMessage(e.message, "bad");
  }
  refreshHistory();
  refreshDrift();
  refreshSchedules();
  refreshStatus();
}

// --- the cell check (read-only pre-flight) ------------------------------------

async function checkCell() {
  if (health && health.auth_required && !token && !askToken()) return;
  const button = $("btn-check");
  button.disabled = true;
  showMessage("checking the cell (read-only: nothing moves) …", "");
  try {
    const report = await apiJson("/checks", { method: "POST" });
    showCheck(report);
    showMessage(report.ok ? "the cell is ready" : "the cell is not ready: see the cell check", report.ok ? "ok" : "bad");
  } catch (e) {
    showMessage(`could not check the cell: ${e.message}`, "bad");
  } finally {
    button.disabled = false;
  }
}

function showCheck(report) {
  $("cell-check").hidden = false;
  $("check-verdict").textContent = report.ok ? "READY" : "NOT READY";
  $("check-verdict").className = "verdict " + (report.ok ? "ok" : "bad");
  $("check-time").textContent = report.checked_at ? new Date(report.checked_at).toLocaleString() : "";
  const body = $("check-table").querySelector("tbody");
  body.innerHTML = "";
  for (const item of report.items) {
    const tr = document.createElement("tr");
    tr.dataset.status = item.status;
    for (const [text, cls] of [[{ pass: "✔", warn: "!", fail: "✘" }[item.status] || "?", "st-" + item.status],
                               [item.name, ""], [item.message, ""], [item.fix || "", "muted"]]) {
      const td = document.createElement("td");
      td.textContent = text;
      if (cls) td.className = cls;
      tr.appendChild(td);
    }
    body.appendChild(tr);
  }
  const connection = report.items.find((i) => i.name === "connection");
  const mode = report.items.find((i) => /robot mode|safety/.test(i.name));
  if (connection) {
    const ok = connection.status === "pass";
    robotChecked = { text: ok ? `robot: connected${mode ? ", " + mode.message : ""}` : "robot: not reachable",
                     kind: ok ? "ok" : "bad", at: report.checked_at || new Date().toISOString() };
    pill("st-robot", robotChecked.text, robotChecked.kind);
  }
  const cam = report.items.find((i) => i.name === "camera");
  if (cam) pill("st-camera", `camera: ${cam.status === "pass" ? "streaming" : cam.status}`, cam.status === "pass" ? "ok" : "bad");
}

// --- the result ------------------------------------------------------------

function cameraName(result) {
  return ["T_base_camera", "T_flange_camera"].find((k) => k in result);
}

function difference(A, B) {
  // rotation angle of R_A^T R_B [deg] and translation distance [mm]
  let tr = 0;
  for (let i = 0; i < 3; i++) for (let k = 0; k < 3; k++) tr += A[k][i] * B[k][i];
  const angle = Math.acos(Math.max(-1, Math.min(1, (tr - 1) / 2))) * 180 / Math.PI;
  const dt = Math.hypot(A[0][3] - B[0][3], A[1][3] - B[1][3], A[2][3] - B[2][3]) * 1000;
  return { mm: dt, deg: angle };
}

function verdictOf(r) {
  // how a result was judged: {text, ok, why[]} (a verify by its drift, a calibration by acceptance)
  const v = r.verdict || {};
  if (v.kind === "drift") {
    const ok = v.within_limits === true;
    return { text: v.within_limits === null ? "NO DRIFT FIGURE" : (ok ? "DRIFT WITHIN LIMITS" : "DRIFT EXCEEDED"),
             ok, drift: true, why: [v.summary], short: v.within_limits === null ? "no drift figure" :
             `drift ${ok ? "within limits" : "exceeded"}: ${v.drift_mm.toFixed(3)} mm, ${v.drift_deg.toFixed(4)} deg` };
  }
  if (r.accepted === undefined) return null;
  return { text: r.accepted ? "ACCEPTED" : "NOT ACCEPTED", ok: r.accepted === true, drift: false,
           why: r.why || [], short: r.accepted ? "accepted" : "not accepted" };
}

function showSigma(r) {
  // the camera's 1-sigma on one basis: statistical (headline) and including the arm's accuracy,
  // each beside the plan's prediction on the same basis
  const sig = r.sigma || {};
  const u = r.uncertainty || {};
  const m = sig.measured || { statistical: u.statistical || u, including_robot_accuracy: u, robot_accuracy: u.robot_accuracy || {} };
  const p = sig.predicted;
  const fmt = (f) => f && f.translation_mm_1sigma !== undefined ? `${f.translation_mm_1sigma.toFixed(3)} mm, ${f.rotation_deg_1sigma.toFixed(4)} deg` : "–";
  $("res-sigma").textContent = fmt(m.statistical);
  $("res-sigma-predicted").textContent = p ? `(the plan predicted ${fmt(p.statistical)})` : "";
  const acc = m.robot_accuracy || {};
  $("res-sigma-arm").textContent = fmt(m.including_robot_accuracy);
  $("res-sigma-arm-detail").textContent = `(the arm's declared accuracy ${acc.mm || 0} mm, ${acc.deg || 0} deg` +
    (p ? `; the plan predicted ${fmt(p.including_robot_accuracy)})` : ")");
}

function showResult(job) {
  const r = job.result;
  const name = cameraName(r);
  $("result").hidden = false;
  const verdict = verdictOf(r) || { text: "", ok: false, drift: false, why: [] };
  $("res-verdict").textContent = verdict.text;
  $("res-verdict").className = "verdict " + (verdict.ok ? "ok" : "bad");
  $("result").dataset.kind = verdict.drift ? "drift" : "acceptance";
  // a verify's pose is a measurement, not for a robot program (older verify records have no verdict)
  const measurement = verdict.drift || job.mode === "verify";
  $("res-paste").hidden = measurement;
  $("res-verify-note").hidden = !measurement;
  $("res-why").innerHTML = "";
  for (const w of verdict.why) {
    const li = document.createElement("li");
    li.textContent = w;
    $("res-why").appendChild(li);
  }
  $("res-name").textContent = name || "camera";
  const M = r[name] || [];
  $("res-matrix").textContent = M.map((row) => row.map((v) => v.toFixed(6).padStart(11)).join(" ")).join("\n");
  const f = r.formats || {};
  $("res-ur").textContent = f.ur_pose_polyscope || "";
  $("res-ros").textContent = f.ros_static_transform_publisher || "";
  showSigma(r);
  if (previousTransform && previousTransform.matrix && M.length && previousTransform.job_id !== job.id) {
    const d = difference(previousTransform.matrix, M);
    $("res-change").textContent = `${d.mm.toFixed(3)} mm, ${d.deg.toFixed(4)} deg`;
  } else {
    $("res-change").textContent = "no previous transform";
  }
  $("res-report").onclick = (e) => { e.preventDefault(); openReport(job.id); };
  $("res-report").href = `/calibrations/${job.id}/report`;
  showTouchError(job);
}

// the result's predicted touch error (its touch_error block; the CLI and the report say the same)
function touchLines(t) {
  const mm = (v) => (v === null || v === undefined ? "n/a" : Number(v).toFixed(3));
  const u = t.uncorrected || {}, c = t.corrected || {};
  if (t.basis === "kinematics") {
    const sys = t.systematic || {};
    return [`without correction (this camera pose, the controller's IK): RMS ${mm(u.rms)} mm, max ${mm(u.max)} mm ` +
              `(the estimated arm's systematic error, RMS ${mm(sys.rms)} mm, and the estimate's 1-sigma)`,
            `with correction (handeye correct; the estimate's 1-sigma): RMS ${mm(c.rms)} mm, max ${mm(c.max)} mm`];
  }
  return [`transform only (the camera's 1-sigma at the tip; the arm taken as the controller's model): RMS ${mm(u.rms)} mm, max ${mm(u.max)} mm`,
          `correction unavailable: ${t.correction_unavailable}`];
}

function reachText(t) {
  const g = t.grid || {};
  const n = ["x_m", "y_m", "z_m"].reduce((k, a) => k * (g[a] || []).length, 1);
  const reached = (t.uncorrected || {}).points || 0;
  return reached === n ? `${reached} points` : `${reached} of ${n} points within reach`;
}

async function showTouchError(job) {
  const t = (job.result || {}).touch_error;
  $("res-touch").hidden = !t;
  $("res-touch-map").hidden = true;
  if (!t) return;
  const task = t.task || {}, lo = task.box_min_m || [], hi = task.box_max_m || [];
  $("res-touch-volume").textContent = `(${t.task_from === "given" ? "given task box" : "box of the samples"}, ` +
    lo.map((a, i) => (1000 * (hi[i] - a)).toFixed(0)).join(" x ") + ` mm, ${reachText(t)})`;
  $("res-touch-lines").innerHTML = "";
  for (const line of touchLines(t)) {
    const li = document.createElement("li");
    li.textContent = line;
    $("res-touch-lines").appendChild(li);
  }
  let r;
  try { r = await api(`/calibrations/${job.id}/touch-error.svg`); } catch (e) { return; }
  if (r.ok) {
    const img = $("res-touch-map");
    const old = img.src;
    img.onload = () => { img.hidden = false; };
    img.src = URL.createObjectURL(await r.blob());
    if (old && old.startsWith("blob:")) URL.revokeObjectURL(old);
  }
}

async function openReport(id) {
  const win = window.open("", "_blank");
  const r = await api(`/calibrations/${id}/report`);
  const html = await r.text();
  if (win) { win.document.open(); win.document.write(html); win.document.close(); }
}

// --- history ---------------------------------------------------------------

async function refreshHistory() {
  let page;
  try { page = await apiJson("/calibrations?limit=50"); } catch (e) { return; }
  const body = $("history-table").querySelector("tbody");
  const ticked = new Set(picked().map((tr) => tr.dataset.id));  // a redraw keeps the ticks
  body.innerHTML = "";
  historyPending = page.items.some((job) => job.archive && job.archive.state === "pending");
  for (const job of page.items) {
    const tr = document.createElement("tr");
    tr.dataset.id = job.id;
    const r = job.result || {};
    const u = r.uncertainty || {};
    const stat = u.statistical || u;
    const verdict = verdictOf(r);
    const cells = [
      `<input type="checkbox" class="pick" ${cameraName(r) ? "" : "disabled"}>`,
      job.finished_at ? new Date(job.finished_at).toLocaleString() : "running",
      `${job.mode} · ${triggerText(job.trigger)}`, job.state + (job.active ? " · active" : ""),
      stat.translation_mm_1sigma !== undefined ? `${stat.translation_mm_1sigma.toFixed(3)} mm / ${stat.rotation_deg_1sigma.toFixed(4)} deg` : "",
      verdict ? verdict.short : "",
      (archiveState(job.archive) || { short: "" }).short,
      "",
    ];
    tr.innerHTML = cells.map((c) => `<td></td>`).join("");
    cells.forEach((c, i) => { if (i === 0) tr.children[i].innerHTML = c; else tr.children[i].textContent = c; });
    const logCell = tr.children[6];
    const arc = archiveState(job.archive);
    logCell.className = "archive" + (arc ? " " + arc.kind : "");
    if (arc) { logCell.title = arc.text; logCell.dataset.archive = arc.state; }
    const actions = tr.lastChild;
    if (job.mode === "calibrate" && job.state === "succeeded" && r.accepted && !job.active) {
      const b = document.createElement("button");
      b.textContent = "activate";
      b.className = "activate";
      b.onclick = () => activateJob(job);
      actions.appendChild(b);
    }
    if (cameraName(r)) {
      const rep = document.createElement("button");
      rep.textContent = "report";
      rep.onclick = () => openReport(job.id);
      actions.appendChild(rep);
    }
    tr.querySelector(".pick").onchange = updateCompare;
    tr.querySelector(".pick").checked = ticked.has(job.id) && !tr.querySelector(".pick").disabled;
    tr.dataset.matrix = cameraName(r) ? JSON.stringify(r[cameraName(r)]) : "";
    body.appendChild(tr);
  }
  updateCompare();
}

async function activateJob(job) {
  // replacing the active transform changes what every robot program reads: ask first
  let current = "none";
  try {
    const t = await activeTransform();
    if (t) current = `${t.name || "transform"} of ${new Date(t.calibrated_at).toLocaleString()}`;
  } catch (e) { /* shown as "none" */ }
  const when = job.finished_at ? new Date(job.finished_at).toLocaleString() : job.id;
  if (!window.confirm(`Make the calibration of ${when} the active transform?\n\nIt replaces the active one (${current}); ` +
                      "robot programs that read the transform get the new one from now on.")) {
    showMessage("not activated: the active transform is unchanged", "");
    return;
  }
  try { await apiJson(`/calibrations/${job.id}/activate`, { method: "POST" }); showMessage("activated", "ok"); }
  catch (e) { showMessage(e.message, "bad"); }
  refreshHistory(); refreshStatus();
}

function picked() {
  return [...document.querySelectorAll("#history-table .pick:checked")].map((c) => c.closest("tr"));
}

function updateCompare() {
  $("btn-compare").disabled = picked().length !== 2;
}

function compare() {
  const [a, b] = picked();
  const d = difference(JSON.parse(a.dataset.matrix), JSON.parse(b.dataset.matrix));
  $("compare-out").textContent = `the two camera transforms differ by ${d.mm.toFixed(3)} mm and ${d.deg.toFixed(4)} deg`;
}

async function refreshDrift() {
  let r;
  try { r = await api("/drift.svg"); } catch (e) { return; }
  if (r.ok) {
    const img = $("drift-plot");
    const old = img.src;
    img.onload = () => { img.hidden = false; };
    img.src = URL.createObjectURL(await r.blob());
    if (old && old.startsWith("blob:")) URL.revokeObjectURL(old);
  }
}

// --- schedules -------------------------------------------------------------

async function refreshSchedules() {
  let list;
  try { list = await apiJson("/schedules"); } catch (e) { return; }
  const body = $("schedule-table").querySelector("tbody");
  body.innerHTML = "";
  for (const s of list) {
    const tr = document.createElement("tr");
    tr.dataset.name = s.name;
    tr.innerHTML = `<td>${s.name}</td><td><input class="cron" value=""></td>` +
      `<td><select class="mode"><option>verify</option><option>recalibrate</option></select></td>` +
      `<td><input type="checkbox" class="enabled"></td><td class="next"></td>` +
      `<td><button class="save">save</button> <button class="delete">delete</button></td>`;
    tr.querySelector(".next").textContent = nextRunText(s);
    tr.querySelector(".cron").value = s.cron;
    tr.querySelector(".mode").value = s.mode;
    tr.querySelector(".enabled").checked = s.enabled;
    tr.querySelector(".save").onclick = () => saveSchedule(s.name, tr.querySelector(".cron").value, tr.querySelector(".mode").value, tr.querySelector(".enabled").checked);
    tr.querySelector(".delete").onclick = async () => {
      const r = await api(`/schedules/${encodeURIComponent(s.name)}`, { method: "DELETE" });
      if (!r.ok) showMessage(`could not delete: ${r.status}`, "bad");
      refreshSchedules();
    };
    body.appendChild(tr);
  }
}

function nextRunText(s) {
  const next = s.next_run_at ? new Date(s.next_run_at).toLocaleString() : "–";
  if (!s.queued_due_at) return next;
  return `queued since ${new Date(s.queued_due_at).toLocaleTimeString()}: waits for the robot (then ${next})`;
}

function updateScheduleTimes(list) {
  // the next run of every schedule, kept current without disturbing an edit in the table
  const rows = [...document.querySelectorAll("#schedule-table tbody tr")];
  const names = rows.map((tr) => tr.dataset.name).sort().join("\n");
  if (names !== list.map((s) => s.name).sort().join("\n")) {
    if (!$("schedule-table").contains(document.activeElement)) refreshSchedules();
    return;
  }
  for (const tr of rows) {
    const s = list.find((x) => x.name === tr.dataset.name);
    const cell = tr.querySelector(".next");
    if (s && cell) cell.textContent = nextRunText(s);
  }
}

async function saveSchedule(name, cron, mode, enabled) {
  try {
    await apiJson(`/schedules/${encodeURIComponent(name)}`, { method: "PUT", body: { cron, mode, enabled } });
    showMessage(`schedule ${name} saved`, "ok");
  } catch (e) {
    showMessage(`schedule ${name}: ${e.message}`, "bad");
  }
  refreshSchedules();
  refreshStatus();
}

// --- wiring ----------------------------------------------------------------

$("btn-token").onclick = askToken;
$("btn-calibrate").onclick = () => start("calibrate");
$("btn-verify").onclick = () => start("verify");
$("btn-check").onclick = checkCell;
$("btn-cancel").onclick = async () => {
  if (!currentJob) return;
  try { await apiJson(`/calibrations/${currentJob}/cancel`, { method: "POST", headers: { "X-Handeye-Client": "dashboard" } }); } catch (e) { showMessage(e.message, "bad"); }
};
$("btn-approve").onclick = approveStage;
$("plan-preview").onclick = openSheet;
$("sheet-full").onclick = closeSheet;
document.addEventListener("keydown", (e) => { if (e.key === "Escape") closeSheet(); });
$("btn-compare").onclick = compare;
$("schedule-form").onsubmit = (e) => {
  e.preventDefault();
  saveSchedule($("sc-name").value.trim(), $("sc-cron").value.trim(), $("sc-mode").value, $("sc-enabled").checked);
};
for (const b of document.querySelectorAll("button.copy")) {
  b.onclick = async () => {
    const text = $(b.dataset.copy).textContent;
    try { await navigator.clipboard.writeText(text); b.textContent = "copied"; }
    catch (e) {
      const range = document.createRange();
      range.selectNodeContents($(b.dataset.copy));
      const sel = window.getSelection(); sel.removeAllRanges(); sel.addRange(range);
      b.textContent = "selected: press Ctrl+C";
    }
    setTimeout(() => { b.textContent = "copy"; }, 2000);
  };
}

refreshStatus();
refreshHistory();
refreshDrift();
refreshSchedules();
setInterval(refreshStatus, 3000);
