// A second language on marble's wire: a generic npm msgpack library, no marble code.
//
//   node roundtrip.mjs VECTORS_DIR OUT_DIR
//
// For each golden vector NAME (VECTORS_DIR/NAME.json + NAME.msgpack):
//   * encodes the JSON with @msgpack/msgpack in several legitimate ways and writes OUT_DIR/NAME.VARIANT.msgpack:
//       default     - the library's defaults (whole numbers as integers, other numbers as float64)
//       sorted_keys - map keys sorted (a different key order from marble's)
//       float32     - non-integer numbers as float32
//       ints_as_floats - every number as a float, integers included (breaks the contract: integer fields)
//   * writes the JSON text JavaScript produces (JSON.stringify: 0.0 becomes 0) to OUT_DIR/NAME.node.json;
//   * decodes marble's NAME.msgpack and writes the values to OUT_DIR/NAME.decoded.json.
// Prints one JSON object: per vector, the byte counts of each variant and whether the decoded values deep-equal
// the JSON vector.
import { decode, encode } from "@msgpack/msgpack";
import { isDeepStrictEqual } from "node:util";
import fs from "node:fs";
import path from "node:path";

const VARIANTS = {
  default: {},
  sorted_keys: { sortKeys: true },
  float32: { forceFloat32: true },
  ints_as_floats: { forceIntegerToFloat: true },
};

const [vectorsDir, outDir] = process.argv.slice(2);
if (!vectorsDir || !outDir) {
  console.error("usage: node roundtrip.mjs VECTORS_DIR OUT_DIR");
  process.exit(2);
}
fs.mkdirSync(outDir, { recursive: true });

const report = {};
const names = fs.readdirSync(vectorsDir).filter((f) => f.endsWith(".json")).map((f) => f.slice(0, -5)).sort();
for (const name of names) {
  const value = JSON.parse(fs.readFileSync(path.join(vectorsDir, `${name}.json`), "utf8"));
  const entry = { bytes: {} };
  for (const [variant, options] of Object.entries(VARIANTS)) {
    const bytes = encode(value, options);
    fs.writeFileSync(path.join(outDir, `${name}.${variant}.msgpack`), bytes);
    entry.bytes[variant] = bytes.length;
  }
  fs.writeFileSync(path.join(outDir, `${name}.node.json`), JSON.stringify(value));
  const decoded = decode(fs.readFileSync(path.join(vectorsDir, `${name}.msgpack`)));
  fs.writeFileSync(path.join(outDir, `${name}.decoded.json`), JSON.stringify(decoded));
  entry.decoded_equal = isDeepStrictEqual(decoded, value);
  report[name] = entry;
}
console.log(JSON.stringify({ node: process.version, vectors: report }));
