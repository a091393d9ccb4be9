// Independent check of an ftclab signal log with the official TypeScript MCAP reader.
//
// Usage: node check_mcap.mjs FILE.mcap [TRUNCATED.mcap]
// Prints one JSON object: what @mcap/core's indexed reader sees in FILE (schemas, channels,
// statistics, metadata, and per topic the message count, first/last log time and the first and
// last message decoded with protobufjs from the schema's embedded FileDescriptorSet), what its
// streaming reader sees in FILE, and (optionally) what the streaming reader gets out of a
// truncated copy. The Python test compares this with the data it wrote.
import { readFile } from "node:fs/promises";
import { McapIndexedReader, McapStreamReader } from "@mcap/core";
import { decompress as zstdDecompress } from "fzstd";
import protobuf from "protobufjs";
import "protobufjs/ext/descriptor.js";

const decompressHandlers = {
  zstd: (buffer, decompressedSize) => {
    const out = zstdDecompress(buffer, new Uint8Array(Number(decompressedSize)));
    if (out.byteLength !== Number(decompressedSize)) {
      throw new Error(`zstd: got ${out.byteLength} bytes, expected ${decompressedSize}`);
    }
    return out;
  },
};

function bufferReadable(bytes) {
  return {
    size: async () => BigInt(bytes.byteLength),
    read: async (offset, length) => {
      const start = Number(offset);
      const end = start + Number(length);
      if (end > bytes.byteLength) throw new Error("read past end of file");
      return bytes.subarray(start, end);
    },
  };
}

const types = new Map(); // schema id -> protobufjs Type
function decoderFor(schema) {
  if (!types.has(schema.id)) {
    const root = protobuf.Root.fromDescriptor(schema.data);
    types.set(schema.id, root.lookupType(schema.name));
  }
  const Type = types.get(schema.id);
  return (data) => Type.toObject(Type.decode(data), { arrays: true, defaults: true });
}

async function indexed(bytes) {
  const reader = await McapIndexedReader.Initialize({
    readable: bufferReadable(bytes),
    decompressHandlers,
  });
  const schemas = [...reader.schemasById.values()].map((s) => ({
    id: s.id,
    name: s.name,
    encoding: s.encoding,
  }));
  const channels = [...reader.channelsById.values()].map((c) => ({
    id: c.id,
    topic: c.topic,
    messageEncoding: c.messageEncoding,
    schemaId: c.schemaId,
  }));
  const st = reader.statistics;
  const statistics = st && {
    messageCount: Number(st.messageCount),
    chunkCount: st.chunkCount,
    metadataCount: st.metadataCount,
    channelMessageCounts: Object.fromEntries(
      [...st.channelMessageCounts].map(([id, n]) => [String(id), Number(n)]),
    ),
  };
  const metadata = {};
  for await (const m of reader.readMetadata()) {
    metadata[m.name] = Object.fromEntries(m.metadata);
  }
  const topics = {};
  for await (const msg of reader.readMessages({ validateCrcs: true })) {
    const channel = reader.channelsById.get(msg.channelId);
    const decode = decoderFor(reader.schemasById.get(channel.schemaId));
    let t = topics[channel.topic];
    if (!t) {
      t = topics[channel.topic] = { count: 0, firstLogTime: String(msg.logTime) };
      t.first = decode(msg.data);
    }
    t.count += 1;
    t.lastLogTime = String(msg.logTime);
    t.lastPublishTime = String(msg.publishTime);
    t.lastSequence = msg.sequence;
    t.lastData = msg.data;
  }
  for (const [topic, t] of Object.entries(topics)) {
    const channel = [...reader.channelsById.values()].find((c) => c.topic === topic);
    t.last = decoderFor(reader.schemasById.get(channel.schemaId))(t.lastData);
    delete t.lastData;
  }
  return { schemas, channels, statistics, metadata, topics };
}

function stream(bytes) {
  const reader = new McapStreamReader({ decompressHandlers, validateCrcs: true });
  reader.append(bytes);
  const counts = {};
  const topicOf = new Map();
  const messages = {};
  for (let rec; (rec = reader.nextRecord()); ) {
    counts[rec.type] = (counts[rec.type] ?? 0) + 1;
    if (rec.type === "Channel") topicOf.set(rec.id, rec.topic);
    if (rec.type === "Message") {
      const topic = topicOf.get(rec.channelId);
      messages[topic] = (messages[topic] ?? 0) + 1;
    }
  }
  return { done: reader.done(), records: counts, messages };
}

const [file, truncatedFile] = process.argv.slice(2);
const bytes = new Uint8Array(await readFile(file));
const out = { indexed: await indexed(bytes), stream: stream(bytes) };
if (truncatedFile) {
  out.truncated = stream(new Uint8Array(await readFile(truncatedFile)));
}
process.stdout.write(JSON.stringify(out) + "\n");
