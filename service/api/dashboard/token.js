// The API token of the service's pages (the dashboard, the fleet page), and their requests
// with it. Asked once and kept for this browser tab (sessionStorage), so one answer serves
// every page of the service; a 401 asks again and retries once.
"use strict";

const TOKEN_KEY = "handeye-token";
let token = sessionStorage.getItem(TOKEN_KEY) || "";

function askToken() {
  const t = window.prompt("API token of this service (on the service's computer: handeye token)");
  if (t && t.trim()) {
    token = t.trim();
    sessionStorage.setItem(TOKEN_KEY, token);
    return true;
  }
  return false;
}

// fetch() with the token; a JSON body for the methods that take one
async function api(path, options = {}, retried = false) {
  const headers = Object.assign({}, options.headers || {});
  if (token) headers["Authorization"] = "Bearer " + token;
  let body = options.body;
  if (options.method && options.method !== "GET" && options.method !== "DELETE") {
    headers["Content-Type"] = "application/json";
    body = JSON.stringify(body === undefined ? {} : body);
  }
  const resp = await fetch(path, { method: options.method || "GET", headers, body });
  if (resp.status === 401 && !retried && askToken()) return api(path, options, true);
  return resp;
}

// the answer's JSON; an Error "<status>: <detail>" for an answer that is not 2xx
async function apiJson(path, options = {}) {
  const resp = await api(path, options);
  let data = null;
  try { data = await resp.json(); } catch (e) { data = null; }
  if (!resp.ok) {
    const detail = data && data.detail ? (typeof data.detail === "string" ? data.detail : JSON.stringify(data.detail)) : resp.statusText;
    throw new Error(`${resp.status}: ${detail}`);
  }
  return data;
}
