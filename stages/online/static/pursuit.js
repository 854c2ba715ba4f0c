// The pursuit agent's page: a test game's competency readout (JSON) and its replay (GIF).
"use strict";

const $ = (id) => document.getElementById(id);
const pct = (p) => `${(100 * p).toFixed(0)} %`;

async function play(event) {
  event.preventDefault();
  const id = Number($("game-id").value);
  $("status").textContent = `Replaying game ${id}…`;
  $("replay").hidden = true;
  const res = await fetch(`/pursuit/games/${id}.json`);
  const body = await res.json();
  if (!res.ok) {
    $("status").textContent = body.detail || `error ${res.status}`;
    return;
  }
  $("outcome").textContent = `${body.outcome} after ${body.steps} s`;
  $("p-before").textContent = pct(body.p_capture_before);
  $("supervisor").textContent = body.supervisor;
  $("aborted").textContent = body.aborted ? "would abort" : "continue";
  $("artifacts").textContent = Object.entries(body.artifacts || {}).map(([k, v]) => `${k} ${v}`).join(" · ");
  $("checks").replaceChildren(...body.checks.map((c) => {
    const tr = document.createElement("tr");
    for (const v of [c.t, pct(c.p_capture), c.strategy || "—", c.commitment.toFixed(0)]) {
      const td = document.createElement("td");
      td.textContent = v;
      tr.append(td);
    }
    return tr;
  }));
  const img = $("replay");
  img.onload = () => { img.hidden = false; $("status").textContent = `Game ${id}: ${body.outcome}.`; };
  img.onerror = () => { $("status").textContent = `Game ${id}: the replay could not be rendered.`; };
  img.src = `/pursuit/games/${id}.gif`;
}

$("play-form").addEventListener("submit", play);
