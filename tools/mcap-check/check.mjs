#!/usr/bin/env node
// Check modbench MCAP recordings with the TypeScript MCAP implementation
// (@mcap/core) and Foxglove's ROS 2 CDR decoder, independently of the Python
// `mcap` package and recordings/cdr.py that wrote them. See README.md.
//
//   node tools/mcap-check/check.mjs [--allow-unfinished] FILE...
//
// Exit 0 when every file passed every check, 1 when any check failed, 2 on a
// usage error.

import { createReadStream } from "node:fs";
import { open, stat } from "node:fs/promises";

import { crc32Final, crc32Init, crc32Update } from "@foxglove/crc";
import { parse as parseRosMsg } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import zstd from "@foxglove/wasm-zstd";
import { MCAP_MAGIC, McapIndexedReader, McapStreamReader } from "@mcap/core";
import { FileHandleReadable } from "@mcap/nodejs";

const USAGE = `usage: node check.mjs [--allow-unfinished] FILE...

Checks each MCAP file with @mcap/core: record structure and CRCs (stream
reader over the whole file), header, footer, summary and its CRC, statistics
against the data, and decodes every message with its channel's schema
(ros2msg/cdr via @foxglove/rosmsg2-serialization, jsonschema/json via
JSON.parse and the schema's required keys, types and enums).

  --allow-unfinished  a file without a footer (a recording that was cut off)
                      is checked with the stream reader alone instead of
                      failing; a partial record at its end is ignored
`;

// How many messages of one kind of problem, per channel, are printed.
const MAX_REPORTS = 5;
// Trailing bytes after a CDR message that are accepted as end padding.
const MAX_CDR_TRAILING = 3;

// -- problems ------------------------------------------------------------------------

class Problems {
  constructor() {
    this.list = [];
    this.counts = new Map();
  }
  /** Record a problem; `key` groups repeats (only MAX_REPORTS of a key are kept). */
  add(message, key = message) {
    const n = (this.counts.get(key) ?? 0) + 1;
    this.counts.set(key, n);
    if (n <= MAX_REPORTS) {
      this.list.push(message);
    }
  }
  get total() {
    let n = 0;
    for (const v of this.counts.values()) n += v;
    return n;
  }
  lines() {
    const out = [...this.list];
    for (const [key, n] of this.counts) {
      if (n > MAX_REPORTS) out.push(`... and ${n - MAX_REPORTS} more like: ${key}`);
    }
    return out;
  }
}

// -- decompression -------------------------------------------------------------------

function makeDecompressHandlers() {
  return {
    zstd: (buffer, decompressedSize) => {
      const size = Number(decompressedSize);
      let out;
      try {
        out = zstd.decompress(buffer, size);
      } catch (e) {
        throw new Error(`zstd chunk does not decompress (${e.message}): corrupt chunk data`);
      }
      if (out.byteLength !== size) {
        // wasm-zstd returns what it got; a short chunk is a broken file
        throw new Error(
          `zstd chunk decompressed to ${out.byteLength} bytes, the chunk record says ${size}`,
        );
      }
      return out;
    },
    // lz4 and bz2 are not used by modbench; such a chunk fails as "Unsupported compression"
  };
}

// -- decoders ------------------------------------------------------------------------

function jsonType(v) {
  if (v === null) return "null";
  if (Array.isArray(v)) return "array";
  return typeof v; // object, string, number, boolean
}

function jsonTypeMatches(value, type) {
  const actual = jsonType(value);
  switch (type) {
    case "integer":
      return actual === "number" && Number.isInteger(value);
    case "number":
    case "string":
    case "boolean":
    case "object":
    case "array":
    case "null":
      return actual === type;
    default:
      return true; // a type this checker does not know: no opinion
  }
}

/** The JSON-Schema checks this tool does: top-level required keys, property types, enums. */
function checkJson(schema, value) {
  const errs = [];
  if (schema.type === "object" && jsonType(value) !== "object") {
    return [`is ${jsonType(value)}, the schema says object`];
  }
  if (jsonType(value) !== "object") return errs;
  for (const key of schema.required ?? []) {
    if (!(key in value)) errs.push(`required key "${key}" is missing`);
  }
  for (const [key, prop] of Object.entries(schema.properties ?? {})) {
    if (!(key in value) || typeof prop !== "object" || prop === null) continue;
    const types = Array.isArray(prop.type) ? prop.type : prop.type ? [prop.type] : [];
    if (types.length && !types.some((t) => jsonTypeMatches(value[key], t))) {
      errs.push(`"${key}" is ${jsonType(value[key])}, the schema says ${types.join("|")}`);
    }
    if (Array.isArray(prop.enum) && !prop.enum.includes(value[key])) {
      errs.push(`"${key}" is ${JSON.stringify(value[key])}, not one of ${JSON.stringify(prop.enum)}`);
    }
  }
  return errs;
}

const utf8 = new TextDecoder("utf-8", { fatal: true });

function strictlyIncreasing(a) {
  for (let i = 1; i < a.length; i++) {
    if (!(a[i] > a[i - 1])) return i;
  }
  return -1;
}

function lengthRule(msg, field, factor, n) {
  const len = msg[field]?.length;
  return len === factor * n ? null : `${field} has ${len} values, expected ${factor} x ${n} samples`;
}

/**
 * Content checks of modbench's own block schemas (recordings/schemas.py): sample
 * arrays parallel to t_ns, t_ns strictly increasing within a block, and the MCAP
 * publish time equal to the block's first sample time (what recordings/writer.py
 * writes, so the int64 decode is cross-checked against the record header).
 */
const BLOCK_RULES = {
  "modbench/msg/ImuBlock": { per: { raw_accel: 3, raw_gyro: 3, temperature: 1 } },
  "modbench/msg/TurntableBlock": {
    per: {
      latency_ns: 1,
      position: 1,
      angle: 1,
      velocity: 1,
      current: 1,
      voltage: 1,
      temperature: 1,
      hardware_error: 1,
    },
  },
  "modbench/msg/TruthBlock": {
    per: {
      specific_force: 3,
      rate: 3,
      accel_bias: 3,
      gyro_bias: 3,
      temperature: 1,
      plate_angle: 1,
    },
  },
  "modbench/msg/EstimateBlock": {
    per: (msg) => {
      const k = msg.state_names === "" ? 0 : msg.state_names.split(",").length;
      return { x: k, sigma: k };
    },
  },
};

function checkBlock(schemaName, msg, record) {
  const rule = BLOCK_RULES[schemaName];
  if (!rule) return [];
  const errs = [];
  const t = msg.t_ns;
  const n = t.length;
  if (n === 0) {
    errs.push("block has no samples (t_ns is empty)");
    return errs;
  }
  const i = strictlyIncreasing(t);
  if (i >= 0) errs.push(`t_ns not strictly increasing at sample ${i}: ${t[i - 1]} then ${t[i]}`);
  const per = typeof rule.per === "function" ? rule.per(msg) : rule.per;
  for (const [field, factor] of Object.entries(per)) {
    const e = lengthRule(msg, field, factor, n);
    if (e) errs.push(e);
  }
  if (record.publishTime !== t[0]) {
    errs.push(`publish_time ${record.publishTime} differs from t_ns[0] ${t[0]}`);
  }
  return errs;
}

/**
 * A decoder for one channel: returns {ok, errors[], kind, text?} per message.
 * Throws when the channel cannot be decoded at all (no schema, bad schema).
 */
function makeDecoder(channel, schema) {
  if (!schema) {
    throw new Error(
      channel.schemaId === 0
        ? "channel has no schema (schema id 0)"
        : `channel's schema id ${channel.schemaId} is not in the file`,
    );
  }
  const text = new TextDecoder().decode(schema.data);
  if (schema.encoding === "ros2msg") {
    if (channel.messageEncoding !== "cdr") {
      throw new Error(`ros2msg schema with message encoding "${channel.messageEncoding}", expected cdr`);
    }
    let reader;
    try {
      reader = new MessageReader(parseRosMsg(text, { ros2: true }));
    } catch (e) {
      throw new Error(`ros2msg schema "${schema.name}" does not parse: ${e.message}`);
    }
    return (record) => {
      const data = record.data;
      let msg;
      try {
        msg = reader.readMessage(data);
      } catch (e) {
        return [`CDR decode failed (${data.byteLength} bytes): ${e.message}`];
      }
      const errs = [];
      const used = reader.lastReadByteLength();
      if (data.byteLength - used > MAX_CDR_TRAILING) {
        errs.push(`CDR decode used ${used} of ${data.byteLength} bytes (schema/payload mismatch?)`);
      }
      return errs.concat(checkBlock(schema.name, msg, record));
    };
  }
  if (schema.encoding === "jsonschema") {
    if (channel.messageEncoding !== "json") {
      throw new Error(`jsonschema schema with message encoding "${channel.messageEncoding}", expected json`);
    }
    let js;
    try {
      js = JSON.parse(text);
    } catch (e) {
      throw new Error(`jsonschema "${schema.name}" is not valid JSON: ${e.message}`);
    }
    return (record) => {
      let value;
      try {
        value = JSON.parse(utf8.decode(record.data));
      } catch (e) {
        return [`JSON decode failed: ${e.message}`];
      }
      return checkJson(js, value);
    };
  }
  throw new Error(
    `no decoder for schema encoding "${schema.encoding}" / message encoding "${channel.messageEncoding}"`,
  );
}

// -- per-channel tallies ---------------------------------------------------------------

class Tally {
  constructor() {
    this.byChannel = new Map(); // id -> {count, bytes, decoded, failed, lastSeq, seqBreaks}
    this.total = 0;
    this.start = undefined;
    this.end = undefined;
  }
  add(record) {
    let t = this.byChannel.get(record.channelId);
    if (!t) {
      t = { count: 0, bytes: 0, decoded: 0, failed: 0, lastSeq: undefined, seqBreaks: 0 };
      this.byChannel.set(record.channelId, t);
    }
    t.count += 1;
    t.bytes += record.data.byteLength;
    if (t.lastSeq !== undefined && record.sequence !== t.lastSeq + 1) t.seqBreaks += 1;
    t.lastSeq = record.sequence;
    this.total += 1;
    if (this.start === undefined || record.logTime < this.start) this.start = record.logTime;
    if (this.end === undefined || record.logTime > this.end) this.end = record.logTime;
    return t;
  }
}

/** Decodes messages as they come, with one decoder per channel. */
class Decoding {
  constructor(problems, schemasById, channelsById) {
    this.problems = problems;
    this.schemasById = schemasById;
    this.channelsById = channelsById;
    this.decoders = new Map(); // channel id -> decoder or null (cannot decode)
    this.tally = new Tally();
  }
  decoderFor(channelId) {
    if (this.decoders.has(channelId)) return this.decoders.get(channelId);
    const channel = this.channelsById.get(channelId);
    let dec = null;
    if (!channel) {
      this.problems.add(`message on channel ${channelId}, which has no channel record`);
    } else {
      try {
        dec = makeDecoder(channel, this.schemasById.get(channel.schemaId));
      } catch (e) {
        this.problems.add(`${channel.topic}: ${e.message}`);
      }
    }
    this.decoders.set(channelId, dec);
    return dec;
  }
  message(record) {
    const t = this.tally.add(record);
    const dec = this.decoderFor(record.channelId);
    if (!dec) {
      t.failed += 1;
      return;
    }
    const errs = dec(record);
    if (errs.length) {
      t.failed += 1;
      const topic = this.channelsById.get(record.channelId).topic;
      for (const e of errs) {
        this.problems.add(
          `${topic} message (log time ${record.logTime}, sequence ${record.sequence}): ${e}`,
          `${topic}: ${e.replace(/-?\d+/g, "N")}`,
        );
      }
    } else {
      t.decoded += 1;
    }
  }
}

// -- stream pass -----------------------------------------------------------------------

function sameBytes(a, b) {
  const view = (x) => Buffer.from(x.buffer, x.byteOffset, x.byteLength);
  return a.byteLength === b.byteLength && view(a).equals(view(b));
}

function sameSchema(a, b) {
  return a.id === b.id && a.name === b.name && a.encoding === b.encoding && sameBytes(a.data, b.data);
}

function sameChannel(a, b) {
  if (
    a.id !== b.id ||
    a.topic !== b.topic ||
    a.schemaId !== b.schemaId ||
    a.messageEncoding !== b.messageEncoding ||
    a.metadata.size !== b.metadata.size
  ) {
    return false;
  }
  for (const [k, v] of a.metadata) if (b.metadata.get(k) !== v) return false;
  return true;
}

/**
 * Read the whole file with McapStreamReader (chunk CRCs and record framing
 * validated). Collects what the data section holds; decodes messages too when
 * `decode` is set (files checked without their index).
 */
async function streamPass(path, problems, decode) {
  const reader = new McapStreamReader({
    includeChunks: true,
    validateCrcs: true,
    decompressHandlers: makeDecompressHandlers(),
  });
  const s = {
    header: undefined,
    schemas: new Map(), // data section
    channels: new Map(), // data section
    chunks: 0,
    compressions: new Set(),
    chunksWithoutCrc: 0,
    metadataNames: [],
    attachments: 0,
    done: false,
    trailing: 0,
    tally: undefined,
  };
  const decoding = new Decoding(problems, s.schemas, s.channels);
  const tally = decode ? decoding.tally : new Tally();
  s.tally = tally;
  let inSummary = false;
  let chunk;
  let appended = 0;
  let chunkStart = 0;
  let chunkEnd = 0;

  const onRecord = (r) => {
    switch (r.type) {
      case "Header":
        s.header = r;
        break;
      case "Schema": {
        // the summary's copies are checked against these in the indexed pass
        if (inSummary) break;
        const known = s.schemas.get(r.id);
        if (known && !sameSchema(known, r)) problems.add(`schema id ${r.id} is defined twice, differently`);
        s.schemas.set(r.id, r);
        break;
      }
      case "Channel": {
        // (the stream reader itself refuses a channel id redefined differently)
        if (inSummary) break;
        if (r.schemaId !== 0 && !s.schemas.has(r.schemaId)) {
          problems.add(`channel ${r.id} (${r.topic}) comes before its schema ${r.schemaId}`);
        }
        s.channels.set(r.id, r);
        break;
      }
      case "Chunk":
        chunk = r;
        s.chunks += 1;
        // the chunk record has just been parsed: it ends where the unparsed bytes start
        chunkEnd = appended - reader.bytesRemaining();
        chunkStart = chunkEnd - (9 + 8 + 8 + 8 + 4 + 4 + Buffer.byteLength(r.compression) + 8 + r.records.byteLength);
        s.compressions.add(r.compression || "none");
        if (r.uncompressedCrc === 0) s.chunksWithoutCrc += 1;
        break;
      case "Message": {
        // a record from inside the last chunk leaves the outer reader where the chunk ended
        const inChunk = chunk && appended - reader.bytesRemaining() === chunkEnd;
        if (inChunk && (r.logTime < chunk.messageStartTime || r.logTime > chunk.messageEndTime)) {
          problems.add(
            `message log time ${r.logTime} outside its chunk's [${chunk.messageStartTime}, ${chunk.messageEndTime}]`,
            "message log time outside its chunk's time range",
          );
        }
        if (decode) decoding.message(r);
        else tally.add(r);
        break;
      }
      case "Metadata":
        s.metadataNames.push(r.name);
        break;
      case "Attachment":
        s.attachments += 1;
        break;
      case "DataEnd":
        inSummary = true;
        break;
      case "Statistics":
        if (!inSummary) problems.add("Statistics record in the data section");
        break;
      default:
        break;
    }
  };

  const stream = createReadStream(path, { highWaterMark: 1 << 20 });
  try {
    for await (const data of stream) {
      appended += data.byteLength;
      reader.append(data);
      for (let r; (r = reader.nextRecord()); ) onRecord(r);
      if (reader.done()) break;
    }
  } catch (e) {
    // the reader decompresses and checks a chunk right after handing out its record
    const where =
      chunk && /chunk|compress/i.test(e.message)
        ? ` (chunk ${s.chunks}, bytes ${chunkStart}-${chunkEnd} of the file)`
        : "";
    problems.add(`stream reader: ${e.message}${where}`);
    stream.destroy();
    return s;
  }
  s.done = reader.done();
  s.trailing = s.done ? 0 : reader.bytesRemaining();
  return s;
}

// -- indexed pass ----------------------------------------------------------------------

/** CRC-32 of the file's first `end` bytes (the data section CRC covers magic to DataEnd). */
async function crcOfRange(path, end) {
  let crc = crc32Init();
  if (end > 0) {
    for await (const data of createReadStream(path, { start: 0, end: end - 1, highWaterMark: 1 << 20 })) {
      crc = crc32Update(crc, data);
    }
  }
  return crc32Final(crc);
}

/** Record opcodes in one summary group, parsed by hand (opcode u8, length u64le, body). */
async function groupOpcodes(handle, start, length) {
  const buf = Buffer.alloc(Number(length));
  const { bytesRead } = await handle.read(buf, 0, buf.length, Number(start));
  if (bytesRead !== buf.length) throw new Error(`short read of summary group at ${start}`);
  const ops = [];
  let pos = 0;
  while (pos < buf.length) {
    if (pos + 9 > buf.length) throw new Error(`summary group at ${start} ends inside a record`);
    ops.push(buf[pos]);
    pos += 9 + Number(buf.readBigUInt64LE(pos + 1));
  }
  if (pos !== buf.length) throw new Error(`summary group at ${start} overruns its length`);
  return ops;
}

async function indexedPass(path, problems, s, info) {
  const handle = await open(path, "r");
  try {
    const reader = await McapIndexedReader.Initialize({
      readable: new FileHandleReadable(handle),
      decompressHandlers: makeDecompressHandlers(),
    });
    info.summaryCrc = reader.footer.summaryCrc !== 0 ? "ok" : "not recorded";

    // header, as the indexed reader sees it, must be the stream's
    if (s.header && (reader.header.profile !== s.header.profile || reader.header.library !== s.header.library)) {
      problems.add("indexed and stream readers disagree on the header");
    }

    // the data section CRC (DataEnd), when the writer recorded one
    if (reader.dataSectionCrc !== undefined) {
      const crc = await crcOfRange(path, Number(reader.dataEndOffset));
      if (crc !== reader.dataSectionCrc) {
        problems.add(`data section CRC ${crc} differs from DataEnd's ${reader.dataSectionCrc}`);
        info.dataCrc = "WRONG";
      } else {
        info.dataCrc = "ok";
      }
    } else {
      info.dataCrc = "not recorded";
    }

    // summary schemas and channels = those in the data section
    for (const [id, sch] of s.schemas) {
      const sum = reader.schemasById.get(id);
      if (!sum) problems.add(`schema ${id} (${sch.name}) is in the data but not in the summary`);
      else if (!sameSchema(sum, sch)) problems.add(`schema ${id} differs between data and summary`);
    }
    for (const id of reader.schemasById.keys()) {
      if (!s.schemas.has(id)) problems.add(`summary schema ${id} does not appear in the data section`);
    }
    for (const [id, ch] of s.channels) {
      const sum = reader.channelsById.get(id);
      if (!sum) problems.add(`channel ${id} (${ch.topic}) is in the data but not in the summary`);
      else if (!sameChannel(sum, ch)) problems.add(`channel ${id} (${ch.topic}) differs between data and summary`);
    }
    for (const [id, ch] of reader.channelsById) {
      if (!s.channels.has(id)) problems.add(`summary channel ${id} (${ch.topic}) does not appear in the data section`);
    }

    // summary offsets point at groups of the right records
    for (const so of reader.summaryOffsetsByOpcode.values()) {
      try {
        const ops = await groupOpcodes(handle, so.groupStart, so.groupLength);
        if (ops.some((op) => op !== so.groupOpcode)) {
          problems.add(`summary offset for opcode ${so.groupOpcode} points at other records (${ops})`);
        }
      } catch (e) {
        problems.add(e.message);
      }
    }

    // chunk indexes and metadata indexes against the data
    if (reader.chunkIndexes.length !== s.chunks) {
      problems.add(`${reader.chunkIndexes.length} chunk indexes for ${s.chunks} chunks`);
    }
    const metaNames = [];
    for await (const m of reader.readMetadata()) metaNames.push(m.name);
    if (metaNames.join("\0") !== s.metadataNames.join("\0")) {
      problems.add(`metadata index lists [${metaNames}] but the data holds [${s.metadataNames}]`);
    }

    // every message through the index, decoded with its channel's schema
    const decoding = new Decoding(problems, reader.schemasById, reader.channelsById);
    let last;
    for await (const record of reader.readMessages({ validateCrcs: true })) {
      if (last !== undefined && record.logTime < last) {
        problems.add("indexed reader returned messages out of log-time order");
      }
      last = record.logTime;
      decoding.message(record);
    }
    const tally = decoding.tally;

    // the index reaches the same messages as the stream
    for (const [id, t] of s.tally.byChannel) {
      const it = tally.byChannel.get(id);
      const topic = reader.channelsById.get(id)?.topic ?? `channel ${id}`;
      if (!it || it.count !== t.count || it.bytes !== t.bytes) {
        problems.add(
          `${topic}: the index reaches ${it?.count ?? 0} messages (${it?.bytes ?? 0} bytes), the data holds ${t.count} (${t.bytes} bytes)`,
        );
      }
    }

    // statistics
    const st = reader.statistics;
    if (!st) {
      problems.add("the summary has no Statistics record");
    } else {
      const expect = (what, got, want) => {
        if (got !== want) problems.add(`statistics ${what} is ${got}, the file holds ${want}`);
      };
      expect("message_count", st.messageCount, BigInt(s.tally.total));
      expect("schema_count", st.schemaCount, s.schemas.size);
      expect("channel_count", st.channelCount, s.channels.size);
      expect("chunk_count", st.chunkCount, s.chunks);
      expect("metadata_count", st.metadataCount, s.metadataNames.length);
      expect("attachment_count", st.attachmentCount, s.attachments);
      if (s.tally.total) {
        expect("message_start_time", st.messageStartTime, s.tally.start);
        expect("message_end_time", st.messageEndTime, s.tally.end);
      }
      const ids = new Set([...st.channelMessageCounts.keys(), ...s.tally.byChannel.keys()]);
      for (const id of ids) {
        const topic = reader.channelsById.get(id)?.topic ?? `channel ${id}`;
        const want = BigInt(s.tally.byChannel.get(id)?.count ?? 0);
        const got = st.channelMessageCounts.get(id);
        if (got !== want) {
          problems.add(`statistics count for ${topic} is ${got ?? "absent"}, the file holds ${want}`);
        }
      }
    }
    return { tally, channelsById: reader.channelsById, schemasById: reader.schemasById, statistics: st };
  } finally {
    await handle.close();
  }
}

async function endsWithMagic(path, size) {
  if (size < MCAP_MAGIC.length) return false;
  const handle = await open(path, "r");
  try {
    const buf = Buffer.alloc(MCAP_MAGIC.length);
    await handle.read(buf, 0, buf.length, size - buf.length);
    return buf.equals(Buffer.from(MCAP_MAGIC));
  } finally {
    await handle.close();
  }
}

// -- one file ----------------------------------------------------------------------------

function pad(s, n) {
  s = String(s);
  return s.length >= n ? s : s + " ".repeat(n - s.length);
}

async function checkFile(path, opts) {
  const problems = new Problems();
  const info = {};
  const lines = [];
  let st;
  try {
    st = await stat(path);
  } catch (e) {
    return { ok: false, lines: [`${path}: FAILED`, `  cannot read: ${e.message}`] };
  }
  if (!st.isFile()) {
    return { ok: false, lines: [`${path}: FAILED`, "  not a regular file"] };
  }

  // Pass 1: the stream reader over the whole file. A file that does not end
  // in the magic has no footer: with --allow-unfinished its messages are
  // decoded in this pass, as there is no index to read them through.
  const decodeInStream = opts.allowUnfinished && !(await endsWithMagic(path, st.size));
  const s = await streamPass(path, problems, decodeInStream);
  let result;
  let mode;
  if (s.done && !decodeInStream) {
    mode = "indexed";
    try {
      result = await indexedPass(path, problems, s, info);
    } catch (e) {
      problems.add(`indexed reader: ${e.message}`);
    }
  } else if (problems.total === 0) {
    if (decodeInStream) {
      mode = "stream";
      result = { tally: s.tally, channelsById: s.channels, schemasById: s.schemas, statistics: undefined };
      if (s.trailing) lines.push(`  note: ${s.trailing} bytes of a partial record at the end were ignored`);
    } else {
      problems.add(
        `no footer: the file ends after ${s.chunks} chunks` +
          (s.trailing ? ` and ${s.trailing} bytes of a partial record` : "") +
          " (an unfinished recording? --allow-unfinished checks it without its summary)",
      );
    }
  }

  if (s.header && s.header.profile !== "modbench") {
    lines.push(`  note: profile is "${s.header.profile}", not modbench`);
  }
  if (s.chunksWithoutCrc) problems.add(`${s.chunksWithoutCrc} chunks have no CRC (uncompressed_crc 0)`);

  const head = [""]; // the verdict goes here once every check has run
  if (s.header) {
    const parts = [
      `profile ${JSON.stringify(s.header.profile)}, library ${JSON.stringify(s.header.library)}`,
      `${s.chunks} chunks (${[...s.compressions].join(", ") || "none"})` +
        (s.chunksWithoutCrc ? `, ${s.chunksWithoutCrc} without CRC` : ""),
    ];
    if (mode === "indexed") {
      parts.push(`summary CRC ${info.summaryCrc}`, `data section CRC ${info.dataCrc}`);
      parts.push("messages read through the index");
    } else if (mode) {
      parts.push("no footer or summary: messages read with the stream reader");
    }
    head.push(`  ${parts.join("; ")}`);
  }
  if (result) {
    const { tally, channelsById, schemasById } = result;
    head.push(`  ${pad("id", 3)} ${pad("topic", 20)} ${pad("schema", 30)} ${pad("encoding", 16)} ${pad("messages", 9)} decoded`);
    const ids = [...new Set([...channelsById.keys(), ...tally.byChannel.keys()])].sort((a, b) => a - b);
    let decoded = 0;
    for (const id of ids) {
      const ch = channelsById.get(id);
      const sch = ch ? schemasById.get(ch.schemaId) : undefined;
      const t = tally.byChannel.get(id) ?? { count: 0, decoded: 0, failed: 0 };
      // sequence numbers in file order (the stream pass), modbench numbers each channel 0, 1, ...
      const seqBreaks = s.tally.byChannel.get(id)?.seqBreaks ?? 0;
      decoded += t.decoded;
      const enc = `${sch?.encoding ?? "-"}/${ch?.messageEncoding ?? "-"}`;
      const status = t.failed ? `${t.decoded} ok, ${t.failed} FAILED` : `${t.decoded} ok`;
      head.push(
        `  ${pad(id, 3)} ${pad(ch?.topic ?? "?", 20)} ${pad(sch?.name ?? "(no schema)", 30)} ${pad(enc, 16)} ${pad(t.count, 9)} ${status}`,
      );
      if (seqBreaks && s.header?.profile === "modbench") {
        problems.add(`${ch?.topic ?? id}: sequence numbers jump ${seqBreaks} times (lost messages?)`);
      }
    }
    head.push(
      `  ${tally.total} messages on ${ids.length} channels, ${decoded} decoded with their schemas; ` +
        `metadata: ${s.metadataNames.join(", ") || "none"}`,
    );
  }
  const ok = problems.total === 0;
  head[0] = `${path}: ${ok ? "OK" : "FAILED"}`;
  for (const p of problems.lines()) lines.push(`  error: ${p}`);
  return { ok, lines: head.concat(lines) };
}

// -- main --------------------------------------------------------------------------------

async function main(argv) {
  const files = [];
  const opts = { allowUnfinished: false };
  for (const a of argv) {
    if (a === "--allow-unfinished") opts.allowUnfinished = true;
    else if (a === "-h" || a === "--help") {
      process.stdout.write(USAGE);
      return 0;
    } else if (a.startsWith("-") && a !== "-") {
      process.stderr.write(`unknown option ${a}\n${USAGE}`);
      return 2;
    } else files.push(a);
  }
  if (!files.length) {
    process.stderr.write(USAGE);
    return 2;
  }
  await zstd.isLoaded;
  let failed = 0;
  for (const f of files) {
    const r = await checkFile(f, opts);
    process.stdout.write(r.lines.join("\n") + "\n");
    if (!r.ok) failed += 1;
  }
  const summary =
    failed === 0
      ? `mcap-check: ${files.length} file(s) passed`
      : `mcap-check: ${failed} of ${files.length} file(s) FAILED`;
  process.stdout.write(summary + "\n");
  return failed ? 1 : 0;
}

// `check.mjs x.mcap | head` closing the pipe early is not an error of the file
process.stdout.on("error", (e) => {
  if (e.code !== "EPIPE") throw e;
});

main(process.argv.slice(2)).then(
  (code) => {
    process.exitCode = code;
  },
  (e) => {
    process.stderr.write(`mcap-check: internal error: ${e.stack ?? e}\n`);
    process.exitCode = 1;
  },
);
