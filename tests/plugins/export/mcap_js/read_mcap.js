// Reads an MCAP file with the official TypeScript implementation (@mcap/core), independently of
// the Foxglove SDK that wrote it, decodes each protobuf message with protobufjs from the schema
// (a FileDescriptorSet) the file carries, and prints what it found as one JSON document:
//   {"profile", "library", "schemas": {name: encoding}, "channels": {topic: {schema, encoding}},
//    "messages": [{"topic", "logTime", "payload"}], "metadata": {name: {...}},
//    "streamRecords": {opcodeName: count}}
// Payloads are in Foxglove's JSON form: schema field names, times as {sec, nsec}, bytes as
// base64, enums as numbers, every field present (the form tests/plugins/export compares).
// Two readers: McapIndexedReader (summary section, chunk and message indexes, CRCs) and
// McapStreamReader (every record in order, CRCs), so a file must be right both ways.
// Usage: node read_mcap.js FILE
"use strict";
const fs = require("fs");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const zstd = require("@foxglove/wasm-zstd");
const protobuf = require("protobufjs");
const descriptor = require("protobufjs/ext/descriptor");

const TIMES = new Set([".google.protobuf.Timestamp", ".google.protobuf.Duration"]);

function foxgloveJson(type, message) {
  if (TIMES.has(type.fullName)) return { sec: Number(message.seconds || 0), nsec: Number(message.nanos || 0) };
  const document = {};
  for (const field of type.fieldsArray) {
    field.resolve();
    const value = (item) => {
      if (field.resolvedType instanceof protobuf.Type) return foxgloveJson(field.resolvedType, item || {});
      if (field.type === "bytes") return Buffer.from(item || []).toString("base64");
      if (field.resolvedType instanceof protobuf.Enum) return Number(item || 0);
      if (typeof item === "object" && item !== null && "low" in item) return Number(item.toString());  // Long
      return item === undefined || item === null ? field.typeDefault : item;
    };
    const item = message[field.name];
    document[field.name] = field.repeated ? (item || []).map(value) : value(item);
  }
  return document;
}

async function main() {
  await zstd.isLoaded;
  const decompressHandlers = { zstd: (data, size) => zstd.decompress(data, Number(size)) };
  const bytes = fs.readFileSync(process.argv[2]);
  const readable = {
    size: async () => BigInt(bytes.length),
    read: async (offset, size) => bytes.subarray(Number(offset), Number(offset + size)),
  };
  const reader = await McapIndexedReader.Initialize({ readable, decompressHandlers });
  const schemas = {};
  const types = new Map();
  for (const [id, schema] of reader.schemasById) {
    schemas[schema.name] = schema.encoding;
    if (schema.encoding !== "protobuf") throw new Error(`schema ${schema.name}: encoding ${schema.encoding}`);
    const root = protobuf.Root.fromDescriptor(descriptor.FileDescriptorSet.decode(schema.data));
    types.set(id, root.lookupType(schema.name));
  }
  const channels = {};
  for (const channel of reader.channelsById.values()) {
    channels[channel.topic] = {
      schema: reader.schemasById.get(channel.schemaId).name,
      encoding: channel.messageEncoding,
    };
  }
  const messages = [];
  for await (const message of reader.readMessages({ validateCrcs: true })) {
    const channel = reader.channelsById.get(message.channelId);
    const type = types.get(channel.schemaId);
    messages.push({
      topic: channel.topic,
      logTime: Number(message.logTime),
      payload: foxgloveJson(type, type.decode(message.data)),
    });
  }
  const metadata = {};
  for await (const record of reader.readMetadata()) metadata[record.name] = Object.fromEntries(record.metadata);

  const stream = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  stream.append(bytes);
  const streamRecords = {};
  for (let record; (record = stream.nextRecord()); ) streamRecords[record.type] = (streamRecords[record.type] || 0) + 1;
  if (!stream.done()) throw new Error("stream reader did not reach the footer");

  process.stdout.write(JSON.stringify({
    profile: reader.header.profile, library: reader.header.library, schemas, channels, messages, metadata,
    streamRecords,
  }));
}

main().catch((error) => {
  process.stderr.write(String(error && error.stack || error) + "\n");
  process.exit(1);
});
