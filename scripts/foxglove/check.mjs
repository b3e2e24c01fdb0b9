// Usage (from this folder): npm install; node check.mjs RUN.mcap   (prints the counts by topic)
// Decodes every message of an MCAP record with Foxglove's own libraries
// (@mcap/core reading, @foxglove/rosmsg parsing the ros2msg schemas,
// @foxglove/rosmsg2-serialization decoding CDR) and counts them by topic.
import { McapIndexedReader } from "@mcap/core";
import { parse } from "@foxglove/rosmsg";
import { MessageReader } from "@foxglove/rosmsg2-serialization";
import zstd from "@foxglove/wasm-zstd";
import { open } from "node:fs/promises";

await zstd.isLoaded;
const fh = await open(process.argv[2], "r");
const readable = {
  size: async () => BigInt((await fh.stat()).size),
  read: async (offset, length) => {
    const buf = Buffer.alloc(Number(length));
    await fh.read(buf, 0, Number(length), Number(offset));
    return new Uint8Array(buf.buffer, buf.byteOffset, buf.byteLength);
  },
};
const reader = await McapIndexedReader.Initialize({
  readable,
  decompressHandlers: { zstd: (buf, size) => zstd.decompress(buf, Number(size)) },
});
if (reader.header.profile !== "ros2") throw new Error(`profile ${reader.header.profile}`);
const readers = new Map();
for (const [id, ch] of reader.channelsById) {
  const schema = reader.schemasById.get(ch.schemaId);
  if (ch.messageEncoding !== "cdr" || schema.encoding !== "ros2msg") throw new Error(`${ch.topic}: not ros2`);
  const defs = parse(new TextDecoder().decode(schema.data), { ros2: true });
  readers.set(id, new MessageReader(defs));
}
const counts = {};
let n = 0;
for await (const m of reader.readMessages()) {
  const ch = reader.channelsById.get(m.channelId);
  const msg = readers.get(m.channelId).readMessage(m.data);
  if (msg == null) throw new Error(`${ch.topic}: null`);
  counts[ch.topic] = (counts[ch.topic] ?? 0) + 1;
  n += 1;
}
console.log(JSON.stringify({ messages: n, topics: Object.keys(counts).length, counts }));
