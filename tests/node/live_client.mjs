// A Foxglove WebSocket protocol client (@foxglove/ws-protocol, as the Foxglove app uses):
// connects to the live view, subscribes to the wanted topics as they are advertised,
// and prints one JSON line once each topic has delivered its count of messages:
//   node live_client.mjs ws://127.0.0.1:PORT '{"/drone/1/fix": 3, "/swarm/landmarks": 1}'
// Exit 0 when satisfied, 3 after TIMEOUT_S seconds (4th argument, default 20) without
// (the JSON then says what arrived).
import wsProtocol from "@foxglove/ws-protocol";
import WebSocket from "ws";

const { FoxgloveClient } = wsProtocol;

const url = process.argv[2];
const want = JSON.parse(process.argv[3]);
const timeoutS = Number(process.argv[4] ?? "20");
// foxglove-sdk servers speak the protocol under the subprotocol name foxglove.sdk.v1
// (the same messages as foxglove.websocket.v1, the name this client library knows)
const ws = new WebSocket(url, ["foxglove.sdk.v1", FoxgloveClient.SUPPORTED_SUBPROTOCOL]);
const client = new FoxgloveClient({ ws });
const subs = new Map();
const got = {};
let serverName = null;
const decoder = new TextDecoder();

function done(code, extra) {
  console.log(JSON.stringify({ serverName, got, ...extra }));
  try { client.close(); } catch { /* closing anyway */ }
  process.exit(code);
}

client.on("serverInfo", (info) => { serverName = info.name; });
client.on("error", (err) => done(4, { error: String(err) }));
client.on("advertise", (channels) => {
  for (const ch of channels) {
    if (ch.topic in want && !(ch.topic in got)) {
      const id = client.subscribe(ch.id);
      subs.set(id, ch);
      got[ch.topic] = { schemaName: ch.schemaName, encoding: ch.encoding,
                        schemaEncoding: ch.schemaEncoding, count: 0, first: null };
    }
  }
});
client.on("message", ({ subscriptionId, timestamp, data }) => {
  const ch = subs.get(subscriptionId);
  if (!ch) return;
  const g = got[ch.topic];
  g.count += 1;
  if (g.first === null) {
    g.first = JSON.parse(decoder.decode(data));
    g.firstLogTimeNs = String(timestamp);
  }
  if (Object.entries(want).every(([t, n]) => got[t] && got[t].count >= n)) done(0, {});
});
setTimeout(() => done(3, { timeout: true }), timeoutS * 1000);
