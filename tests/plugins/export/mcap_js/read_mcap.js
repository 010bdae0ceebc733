// Reads an MCAP file with the official TypeScript implementation (@mcap/core), independently of
// the Python `mcap` package that wrote it, and prints what it found as one JSON document:
//   {"profile", "library", "schemas": {name: encoding}, "channels": {topic: {schema, encoding}},
//    "messages": [{"topic", "logTime", "payload"}], "metadata": {name: {...}},
//    "streamRecords": {opcodeName: count}}
// Two readers: McapIndexedReader (summary section, chunk and message indexes, CRCs) and
// McapStreamReader (every record in order, CRCs), so a file must be right both ways.
// Usage: node read_mcap.js FILE
"use strict";
const fs = require("fs");
const { McapIndexedReader, McapStreamReader } = require("@mcap/core");
const zstd = require("@foxglove/wasm-zstd");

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
  for (const schema of reader.schemasById.values()) schemas[schema.name] = schema.encoding;
  const channels = {};
  for (const channel of reader.channelsById.values()) {
    channels[channel.topic] = {
      schema: reader.schemasById.get(channel.schemaId).name,
      encoding: channel.messageEncoding,
    };
  }
  const decoder = new TextDecoder();
  const messages = [];
  for await (const message of reader.readMessages({ validateCrcs: true })) {
    messages.push({
      topic: reader.channelsById.get(message.channelId).topic,
      logTime: Number(message.logTime),
      payload: JSON.parse(decoder.decode(message.data)),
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
