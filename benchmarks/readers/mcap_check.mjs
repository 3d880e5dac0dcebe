// Reads an MCAP export with the TypeScript reader (@mcap/core), every CRC validated, and prints its timeline.
// npm install @mcap/core @foxglove/wasm-zstd && node benchmarks/readers/mcap_check.mjs data.mcap
import { McapIndexedReader } from "@mcap/core";
import { open } from "node:fs/promises";
import zstd from "@foxglove/wasm-zstd";
await zstd.isLoaded;
const fh = await open(process.argv[2], "r");
const readable = { size: async () => BigInt((await fh.stat()).size),
  read: async (offset, length) => { const b = new Uint8Array(Number(length)); await fh.read(b, 0, Number(length), Number(offset)); return b; } };
const reader = await McapIndexedReader.Initialize({ readable,
  decompressHandlers: { zstd: (buf, size) => zstd.decompress(buf, Number(size)) } });
let n = 0, prev = -1n, first = null, last = null, rowsOk = true;
for await (const m of reader.readMessages({ validateCrcs: true })) {
  const row = JSON.parse(new TextDecoder().decode(m.data)).row;
  if (row !== n) rowsOk = false;
  if (m.logTime <= prev) throw new Error("time goes back at " + n);
  prev = m.logTime; if (first === null) first = m.logTime; last = m.logTime; n++;
}
const ms = (t) => new Date(Number(t / 1000000n)).toISOString();
console.log(JSON.stringify({ messages: n, rows_in_order: rowsOk, start: ms(first), end: ms(last),
  seconds: Number(last - first) / 1e9, schemas: [...reader.schemasById.values()].map(s => s.name),
  metadata: reader.metadataIndexes.map(m => m.name), attachments: reader.attachmentIndexes.map(a => a.name) }));
