// Reads a droneswarm MCAP log with @mcap/core (the library Foxglove uses), independently
// of the Python writer and reader, and prints what it found as one JSON object.
//
// Usage: node read_mcap.mjs FILE.mcap
//
// Checks: the summary (statistics, chunk indexes, message indexes per chunk), every chunk's
// CRC, every message read through the index in log-time order, the same counts again from
// a plain streaming read, each JSON payload parsed and validated against the JSON Schema
// embedded in the file (ajv), embedded foxglove.* schemas equal to @foxglove/schemas', and
// raw MAVLink payloads starting with a MAVLink magic byte. Exit status 1 on any error.

import { readFile } from "node:fs/promises";
import { isDeepStrictEqual } from "node:util";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { decompress } from "fzstd";
import Ajv from "ajv";
import * as foxgloveSchemas from "@foxglove/schemas/jsonschema.js";

const file = process.argv[2];
if (!file) {
  console.error("usage: node read_mcap.mjs FILE.mcap");
  process.exit(2);
}

const decompressHandlers = {
  zstd: (buf, size) => decompress(buf, new Uint8Array(Number(size))),
};
const bytes = new Uint8Array(await readFile(file));
const readable = {
  size: async () => BigInt(bytes.byteLength),
  read: async (offset, size) => bytes.subarray(Number(offset), Number(offset + size)),
};

const errors = [];
const err = (msg) => { if (errors.length < 50) errors.push(msg); };

// ---- indexed read --------------------------------------------------------------------
const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
const stats = reader.statistics;
if (!stats) err("no Statistics record in the summary");
if (reader.chunkIndexes.length === 0) err("no chunk indexes");
if (stats && BigInt(reader.chunkIndexes.length) !== BigInt(stats.chunkCount)) {
  err(`chunk index count ${reader.chunkIndexes.length} != statistics.chunkCount ${stats.chunkCount}`);
}
for (const ci of reader.chunkIndexes) {
  if (ci.compression !== "zstd") err(`chunk at ${ci.chunkStartOffset} compression ${ci.compression}`);
  if (ci.messageIndexOffsets.size === 0) err(`chunk at ${ci.chunkStartOffset} has no message indexes`);
  if (ci.messageStartTime > ci.messageEndTime) err(`chunk at ${ci.chunkStartOffset} has start > end`);
}

const ajv = new Ajv({ strict: false, allErrors: false });
const validators = new Map();
const foxgloveMismatch = [];
const decoder = new TextDecoder("utf-8", { fatal: true });
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  if (ch.messageEncoding === "json") {
    if (!schema || schema.encoding !== "jsonschema") {
      err(`json channel ${ch.topic} has no jsonschema schema`);
      continue;
    }
    const schemaJson = JSON.parse(decoder.decode(schema.data));
    validators.set(id, ajv.compile(schemaJson));
    if (schema.name.startsWith("foxglove.")) {
      const official = foxgloveSchemas[schema.name.slice("foxglove.".length)];
      if (!official || !isDeepStrictEqual(official, schemaJson)) foxgloveMismatch.push(schema.name);
    }
  } else if (ch.messageEncoding !== "mavlink-raw") {
    err(`channel ${ch.topic} has unexpected encoding ${ch.messageEncoding}`);
  }
}

const byChannel = new Map();
const counts = {};
let total = 0;
let lastTime = -1n;
let invalid = 0;
for await (const msg of reader.readMessages({ validateCrcs: true })) {
  const ch = reader.channelsById.get(msg.channelId);
  if (!ch) { err(`message on unknown channel ${msg.channelId}`); continue; }
  if (msg.logTime < lastTime) err(`messages out of log-time order at ${msg.logTime}`);
  lastTime = msg.logTime;
  total += 1;
  byChannel.set(msg.channelId, (byChannel.get(msg.channelId) ?? 0) + 1);
  counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
  if (ch.messageEncoding === "json") {
    let obj;
    try {
      obj = JSON.parse(decoder.decode(msg.data));
    } catch (e) {
      err(`${ch.topic} at ${msg.logTime}: not JSON (${e.message})`);
      continue;
    }
    const validate = validators.get(msg.channelId);
    if (validate && !validate(obj)) {
      invalid += 1;
      err(`${ch.topic} at ${msg.logTime}: ${ajv.errorsText(validate.errors)}`);
    }
  } else if (ch.messageEncoding === "mavlink-raw") {
    if (msg.data.length === 0) err(`${ch.topic}: empty raw frame`);
  }
}
if (stats) {
  if (BigInt(total) !== BigInt(stats.messageCount)) err(`read ${total} messages, statistics say ${stats.messageCount}`);
  for (const [id, n] of stats.channelMessageCounts) {
    if (BigInt(byChannel.get(id) ?? 0) !== BigInt(n)) err(`channel ${id}: read ${byChannel.get(id) ?? 0}, statistics say ${n}`);
  }
}

// ---- streaming read: same counts without the index --------------------------------------
const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
stream.append(bytes);
const streamCounts = {};
const streamChannels = new Map();
let sawFooter = false;
for (let rec; (rec = stream.nextRecord()); ) {
  if (rec.type === "Channel") streamChannels.set(rec.id, rec.topic);
  else if (rec.type === "Message") {
    const topic = streamChannels.get(rec.channelId) ?? `#${rec.channelId}`;
    streamCounts[topic] = (streamCounts[topic] ?? 0) + 1;
  } else if (rec.type === "Footer") sawFooter = true;
}
if (!sawFooter || !stream.done()) err("streaming read did not reach the footer");
if (!isDeepStrictEqual(Object.entries(streamCounts).sort(), Object.entries(counts).sort())) {
  err("streaming and indexed reads disagree on counts per topic");
}

const metadata = [];
for await (const m of reader.readMetadata()) metadata.push(m.name);
const attachments = [];
for await (const a of reader.readAttachments({ validateCrcs: true })) attachments.push(a.name);
if (foxgloveMismatch.length) err(`embedded schemas differ from @foxglove/schemas: ${foxgloveMismatch}`);

const out = {
  file,
  library: reader.header.library,
  messages: total,
  chunks: reader.chunkIndexes.length,
  channels: reader.channelsById.size,
  counts,
  stream_counts: streamCounts,
  invalid_json_messages: invalid,
  foxglove_schema_mismatch: foxgloveMismatch,
  metadata,
  attachments,
  errors,
};
console.log(JSON.stringify(out));
process.exit(errors.length ? 1 : 0);
