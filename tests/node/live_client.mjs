// Clients of the live view (`ftc launch --live`) built on Foxglove's own
// packages: @foxglove/ws-protocol (the client), @foxglove/rosmsg (parses the
// advertised ros2msg schema) and @foxglove/rosmsg2-serialization (decodes CDR
// with it). Used by tests/tests/live.rs; installed by scripts/node-deps.sh.
//
//   node live_client.mjs run URL OUT.json [--late-step K]
//     full client: subscribes to every channel, decodes every message with
//     the advertised schema alone, writes what it decoded to OUT.json when
//     the server goes away. Beside it, in the same process: a client that
//     subscribes to everything and then stops reading (its socket paused),
//     three clients that send garbage (bad JSON, a binary frame, a frame
//     that is not WebSocket), and, once the full client has seen step K of
//     /leader/state, a late client that records what it is advertised.
//   node live_client.mjs read URL
//     one full client alone, printing how many messages it decoded (per topic).
//   node live_client.mjs layout URL LAYOUT.json
//     one full client alone that subscribes only to the topics the Foxglove
//     layout's panels read (their message paths and topic paths, e.g.
//     docs/foxglove/ftc.json), as Foxglove does with that layout open, and
//     decodes them; prints the counts as `read` does.
//   node live_client.mjs count URL
//     one client subscribing to every channel and only counting what it
//     gets (no decoding), printing the count: the server's side of a
//     client's cost (scripts/bench-live.sh).
//   node live_client.mjs compare OUT.json trajectory.csv
//     the decoded states, outputs, estimates and triggers equal the rows
//     of trajectory.csv (f64 for f64); exit 1 and say where if not.

import { createRequire } from "node:module";
import net from "node:net";
import fs from "node:fs";

// The packages are CommonJS: required, from the directory this file is in (build/node).
const require = createRequire(import.meta.url);
const { FoxgloveClient } = require("@foxglove/ws-protocol");
const { parse: parseMsg } = require("@foxglove/rosmsg");
const { MessageReader } = require("@foxglove/rosmsg2-serialization");
const WebSocket = require("ws");

const SUBPROTOCOLS = ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL];

function connect(url, protocols = SUBPROTOCOLS) {
  const ws = new WebSocket(url, protocols);
  return { ws, client: new FoxgloveClient({ ws }) };
}

// Connects, retrying while the server is not up yet. `setup(c)` adds the
// handlers before the connection opens: the first messages may come in
// the same read as the handshake's answer, before 'open' is handled.
async function openWhenUp(url, deadlineMs, setup = () => {}) {
  const end = Date.now() + deadlineMs;
  for (;;) {
    const c = connect(url);
    setup(c);
    const ok = await new Promise((resolve) => {
      c.ws.once("open", () => resolve(true));
      c.ws.once("error", () => resolve(false));
    });
    if (ok) return c;
    if (Date.now() > end) throw new Error(`no server at ${url}`);
    await new Promise((r) => setTimeout(r, 100));
  }
}

function agentOf(topic) {
  const ns = topic.split("/")[1];
  if (ns === "leader") return 0;
  const m = /^follower_(\d+)$/.exec(ns);
  return m ? Number(m[1]) : null;
}

// Which trajectory.csv columns a message fills: [column prefix, field].
const COLUMNS = {
  state: [["x", "x"], ["f_a", "f_a"], ["f_s", "f_s"]],
  output: [["y", "y"], ["u", "u"]],
  estimate: [["x_hat", "x_hat"], ["f_a_hat", "f_a_hat"], ["f_s_hat", "f_s_hat"]],
  trigger: [["triggered", "fired"], ["sigma", "sigma"], ["err_norm", "err_norm"]],
};

async function fullClient(url, lateStep, onLate, share, only = null) {
  const out = {
    channels: {},
    messages: {},
    undecodable: [],
    rows: {},
    derived: {},
    statuses: [],
  };
  share(out);
  const readers = new Map(); // subscription id -> {channel, decode}
  let lateFired = false;
  let closed;
  const done = new Promise((resolve) => (closed = resolve));
  const setup = (c) => {
    const { client } = c;
    out.step = -1; // the last step of /leader/state seen
    client.on("serverInfo", (info) => {
      out.serverInfo = info;
      if (info.capabilities.includes("parameters")) client.getParameters([], "all");
    });
    client.on("parameterValues", (p) => {
      out.parameters = { id: p.id, values: Object.fromEntries(p.parameters.map((x) => [x.name, x.value])) };
    });
    client.on("status", (s) => out.statuses.push(s));
    client.on("advertise", (channels) => {
      for (const ch of channels) {
        if (only && !only.has(ch.topic)) continue;
        out.channels[ch.topic] = {
          id: ch.id,
          encoding: ch.encoding,
          schemaName: ch.schemaName,
          schemaEncoding: ch.schemaEncoding,
        };
        let decode;
        if (ch.encoding === "cdr" && ch.schemaEncoding === "ros2msg") {
          const reader = new MessageReader(parseMsg(ch.schema, { ros2: true }));
          decode = (data) => reader.readMessage(data);
        } else if (ch.encoding === "json") {
          JSON.parse(ch.schema); // a jsonschema, itself JSON
          const td = new TextDecoder();
          decode = (data) => JSON.parse(td.decode(data));
        } else {
          out.undecodable.push(`${ch.topic}: encoding ${ch.encoding}/${ch.schemaEncoding}`);
          continue;
        }
        const sub = client.subscribe(ch.id);
        readers.set(sub, { topic: ch.topic, decode });
      }
    });
    client.on("message", ({ subscriptionId, data }) => {
      const r = readers.get(subscriptionId);
      if (!r) return;
      const bytes = new Uint8Array(data.buffer, data.byteOffset, data.byteLength);
      let m;
      try {
        m = r.decode(bytes);
      } catch (e) {
        out.undecodable.push(`${r.topic}: ${e}`);
        return;
      }
      out.messages[r.topic] = (out.messages[r.topic] ?? 0) + 1;
      if (r.topic.startsWith("/ftc/live/")) {
        (out.derived[r.topic] ??= []).push(m);
        return;
      }
      const last = r.topic.split("/").pop();
      const agent = agentOf(r.topic);
      if (agent === null || !(last in COLUMNS)) return;
      const key = `${m.step},${agent}`;
      const row = (out.rows[key] ??= {});
      for (const [col, field] of COLUMNS[last]) {
        const v = m[field];
        if (typeof v === "boolean") row[col] = [v ? 1 : 0];
        else if (typeof v === "number") row[col] = [v];
        else row[col] = Array.from(v);
      }
      if (last === "state" && agent === 0) out.step = Number(m.step);
      if (!lateFired && last === "state" && agent === 0 && Number(m.step) >= lateStep) {
        lateFired = true;
        onLate(Number(m.step));
      }
    });
    // Only the attempt that connected ends the client.
    c.ws.once("open", () => client.on("close", closed));
  };
  await openWhenUp(url, 60000, setup);
  await done;
  return out;
}

// Subscribes to every channel, then never reads again (until `done`
// resolves: a paused socket would not see the server close either).
async function stalledClient(url, done) {
  const result = { subscribed: 0 };
  const { ws } = await openWhenUp(url, 60000, ({ ws, client }) => {
    client.on("advertise", (channels) => {
      for (const ch of channels) client.subscribe(ch.id);
      result.subscribed += channels.length;
      // Let the subscriptions go out, then stop reading the socket.
      setTimeout(() => ws._socket.pause(), 50);
    });
    client.on("error", () => {});
  });
  await done;
  ws.terminate();
  return result;
}

// A client that sends `send(ws)` once it is connected; resolves with how it ended.
async function garbageClient(url, what, send) {
  let lastStatus = null;
  const { ws } = await openWhenUp(url, 60000, ({ ws }) => {
    ws.on("message", (data, isBinary) => {
      if (!isBinary) {
        const m = JSON.parse(data.toString());
        if (m.op === "status") lastStatus = m;
      }
    });
    ws.on("error", () => {});
  });
  const t0 = Date.now();
  send(ws);
  const code = await new Promise((resolve) => ws.on("close", (c) => resolve(c)));
  return { what, closeCode: code, ms: Date.now() - t0, lastStatus };
}

// The handshake by hand, then bytes that are no WebSocket frame (reserved opcode 0x3, unmasked).
async function rawGarbageClient(url) {
  const u = new URL(url);
  for (;;) {
    const r = await new Promise((resolve) => {
      const s = net.connect(Number(u.port), u.hostname);
      let got = "";
      const t0 = Date.now();
      s.on("error", () => resolve(null));
      s.on("data", (d) => {
        got += d.toString("latin1");
        if (got.includes("\r\n\r\n") && !s.sentGarbage) {
          s.sentGarbage = true;
          s.write(Buffer.from([0x83, 0x05, 1, 2, 3, 4, 5]));
        }
      });
      s.on("close", () => resolve({ what: "not a WebSocket frame", upgraded: got.startsWith("HTTP/1.1 101"), ms: Date.now() - t0 }));
      s.write(
        `GET / HTTP/1.1\r\nHost: ${u.host}\r\nUpgrade: websocket\r\nConnection: Upgrade\r\n` +
          `Sec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\nSec-WebSocket-Version: 13\r\n` +
          `Sec-WebSocket-Protocol: foxglove.websocket.v1\r\n\r\n`,
      );
    });
    if (r) return r;
    await new Promise((res) => setTimeout(res, 100));
  }
}

// Connects mid-run and records the channels it is advertised.
// (`step()`: the full client's last step when this one was advertised).
async function lateClient(url, atStep, step) {
  let advertised;
  const got = new Promise((resolve) => (advertised = resolve));
  const { client } = await openWhenUp(url, 10000, ({ client }) => {
    client.on("advertise", (chs) => advertised(chs.map((c) => c.topic)));
  });
  const topics = await got;
  const stepWhenAdvertised = step();
  client.close();
  return { atStep, stepWhenAdvertised, topics };
}

async function run(url, outPath, lateStep) {
  let late = null;
  let fullOut = null;
  const full = fullClient(url, lateStep, (step) => {
    late = lateClient(url, step, () => fullOut?.step ?? -1);
  }, (o) => (fullOut = o));
  const stalled = stalledClient(url, full);
  const garbage = Promise.all([
    garbageClient(url, "bad JSON", (ws) => ws.send("{this is not json")),
    garbageClient(url, "binary frame", (ws) => ws.send(Buffer.from([0xff, 1, 2, 3]))),
    rawGarbageClient(url),
  ]);
  const out = await full;
  out.stalled = await stalled;
  out.garbage = await garbage;
  out.late = late ? await late : null;
  // The full client's view of the run when the late one was advertised.
  fs.writeFileSync(outPath, JSON.stringify(out));
}

function compare(outPath, csvPath) {
  const out = JSON.parse(fs.readFileSync(outPath, "utf8"));
  const lines = fs.readFileSync(csvPath, "utf8").trim().split("\n");
  const header = lines[0].split(",");
  let checked = 0;
  const errors = [];
  for (const line of lines.slice(1)) {
    const cells = line.split(",");
    const key = `${cells[0]},${cells[1]}`;
    const row = out.rows[key];
    if (!row) {
      errors.push(`row ${key} (step, agent) never decoded`);
      continue;
    }
    for (let c = 2; c < header.length; c++) {
      const m = /^(.*?)(?:_(\d+))?$/.exec(header[c]);
      let col = header[c];
      let idx = 0;
      if (!(col in row) && m[2] !== undefined) {
        col = m[1];
        idx = Number(m[2]);
      }
      const got = row[col]?.[idx];
      const want = Number(cells[c]);
      if (got !== want) errors.push(`row ${key} ${header[c]}: decoded ${got}, trajectory.csv ${cells[c]}`);
      checked++;
    }
  }
  const summary = { rows: lines.length - 1, values: checked, mismatches: errors.length, first: errors.slice(0, 5) };
  console.log(JSON.stringify(summary));
  process.exit(errors.length === 0 && checked > 0 ? 0 : 1);
}

const [cmd, a, b, ...rest] = process.argv.slice(2);
if (cmd === "run") {
  const i = rest.indexOf("--late-step");
  await run(a, b, i >= 0 ? Number(rest[i + 1]) : 50);
} else if (cmd === "read") {
  // One client reading and decoding everything (scripts/bench-live.sh).
  const out = await fullClient(a, Infinity, () => {}, () => {});
  const total = Object.values(out.messages).reduce((x, y) => x + y, 0);
  console.log(JSON.stringify({ total, undecodable: out.undecodable, messages: out.messages }));
} else if (cmd === "layout") {
  // The topics of a Foxglove layout: every message path ("value") and topic
  // path ("topicPath") names a topic up to its first "." or "[" (ROS names
  // have neither).
  const topics = new Set();
  const walk = (v, key) => {
    if (typeof v === "string" && (key === "value" || key === "topicPath") && v.startsWith("/")) {
      topics.add(v.split(/[.[]/)[0]);
    } else if (v && typeof v === "object") {
      for (const [k, x] of Object.entries(v)) walk(x, Array.isArray(v) ? key : k);
    }
  };
  walk(JSON.parse(fs.readFileSync(b, "utf8")), null);
  if (topics.size === 0) {
    console.error(`${b}: no topics in the layout`);
    process.exit(2);
  }
  const out = await fullClient(a, Infinity, () => {}, () => {}, topics);
  const total = Object.values(out.messages).reduce((x, y) => x + y, 0);
  console.log(JSON.stringify({
    total,
    layoutTopics: [...topics].sort(),
    subscribed: Object.keys(out.channels).sort(),
    undecodable: out.undecodable,
    messages: out.messages,
  }));
} else if (cmd === "count") {
  let total = 0;
  let closed;
  const done = new Promise((resolve) => (closed = resolve));
  await openWhenUp(a, 60000, (c) => {
    c.client.on("advertise", (channels) => {
      for (const ch of channels) c.client.subscribe(ch.id);
    });
    c.client.on("message", () => (total += 1));
    c.ws.once("open", () => c.client.on("close", closed));
  });
  await done;
  console.log(JSON.stringify({ total }));
} else if (cmd === "compare") {
  compare(a, b);
} else {
  console.error("usage: live_client.mjs run URL OUT.json [--late-step K] | read URL | layout URL LAYOUT.json | count URL | compare OUT.json trajectory.csv");
  process.exit(2);
}
