// The wire contract, checked from a second language (Node.js).
//
// For every protocol/vectors/<Model>.msgpack this script
//   1. decodes it with an independent msgpack codec (@msgpack/msgpack; bin -> Uint8Array),
//   2. walks the decoded value beside protocol/schema/<Model>.json: msgpack bin must sit exactly
//      where the schema says `type: string, format: binary`, and nowhere else,
//   3. turns it into its JSON form (bin -> standard base64, as protocol/export.py writes
//      <Model>.json), validates that with ajv (JSON Schema draft 2020-12, strict mode, format
//      `binary` checked as strict base64) and compares it with protocol/vectors/<Model>.json,
//   4. re-encodes it twice -- from the decoded msgpack and from the JSON vector -- with the
//      rules of docs/protocol.md §1 (floats as float64 wherever the schema says `number`, ints as the smallest
//      msgpack int, bytes as bin, nil for null, every field present) and compares the bytes with
//      the golden file,
//   5. checks the rule the schema cannot say (NDArray data length),
//   6. validates mutated messages (unknown field at the top and nested, wrong types, a required
//      field missing, schema_version missing, bad base64, a str where bin belongs, an Image with
//      both bodies or none) and requires every one to be refused,
//   7. checks that every payload of protocol/vectors/refused/ (strict wire types: true, 1.0 or "1"
//      for an integer, 0 or 1 for a boolean) breaks its schema at the field its index names.
//
// Key order: the schema files list `properties` in the models' definition order (schema_version
// first), which is the order the Python encoder writes map keys in. The re-encoder takes each
// map's key order from the golden bytes, and the check also counts how many vectors the schema's
// own property order reproduces: every one must, or the contract does not state its bytes.
//
// One line per model, then a closing line `N passed, N failed`; the exit status is 1 on any
// failure.

import { readFileSync, readdirSync, existsSync } from "node:fs";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { isDeepStrictEqual } from "node:util";
import { Buffer } from "node:buffer";
import Ajv2020Module from "ajv/dist/2020.js";
import { Decoder, Encoder } from "@msgpack/msgpack";

const Ajv2020 = Ajv2020Module.default ?? Ajv2020Module;

const HERE = dirname(fileURLToPath(import.meta.url));
// CONFORMANCE_PROTOCOL_DIR points the check at another copy of protocol/ (to test the check itself)
const PROTOCOL = resolve(process.env.CONFORMANCE_PROTOCOL_DIR ?? join(HERE, "..", "..", "protocol"));
const SCHEMA_DIR = join(PROTOCOL, "schema");
const VECTOR_DIR = join(PROTOCOL, "vectors");

const ITEMSIZE = { uint8: 1, int8: 1, uint16: 2, int16: 2, int32: 4, int64: 8, float32: 4, float64: 8, bool: 1 };
const BASE64 = /^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)?$/;

class ContractError extends Error {}

// ---------------------------------------------------------------- msgpack, both directions

/** A float that must travel as msgpack float64 (0xcb) even when its value is integral. */
class F64 {
  constructor(value) {
    this.value = value;
  }
}

// @msgpack/msgpack picks int or float from the JS value alone, and JS cannot tell 1.0 from 1.
// The subclass lets the schema decide: F64 -> float64; a plain number must be an integer and
// goes out as the smallest msgpack int (the library's own encodeNumber); a bigint beyond 2^53
// goes out as uint64/int64, as Python's msgpack does. Everything else (str, bin, map, array,
// nil, bool) is the library's unchanged encoding. These are undeclared internals of the
// pinned version (see package-lock.json), so they are checked before use.
for (const name of ["doEncode", "encodeNumber", "encodeNumberAsFloat", "writeU8", "writeBigUint64", "writeBigInt64"]) {
  if (typeof Encoder.prototype[name] !== "function") {
    throw new Error(`@msgpack/msgpack has no Encoder.${name} any more; check.mjs relies on it (see package-lock.json for the version it was written for)`);
  }
}

class WireEncoder extends Encoder {
  constructor() {
    super({ forceFloat32: false, forceIntegerToFloat: false, useBigInt64: false, sortKeys: false, ignoreUndefined: false });
  }
  doEncode(object, depth) {
    if (object instanceof F64) {
      this.encodeNumberAsFloat(object.value); // forceFloat32 is false: 0xcb + 8 bytes big-endian
    } else if (typeof object === "bigint") {
      if (object >= BigInt(Number.MIN_SAFE_INTEGER) && object <= BigInt(Number.MAX_SAFE_INTEGER)) {
        this.encodeNumber(Number(object));
      } else if (object >= 0n) {
        this.writeU8(0xcf);
        this.writeBigUint64(object);
      } else {
        this.writeU8(0xd3);
        this.writeBigInt64(object);
      }
    } else if (typeof object === "number" && !Number.isSafeInteger(object)) {
      throw new ContractError(`number ${object} reached the encoder without a float64 marker`);
    } else if (object === undefined) {
      throw new ContractError("undefined reached the encoder");
    } else {
      super.doEncode(object, depth);
    }
  }
}

const encoder = new WireEncoder();

const decoder = new Decoder({
  useBigInt64: true, // uint64/int64 come back exact; normalised below to numbers when safe
  mapKeyConverter: (key) => {
    if (typeof key !== "string") throw new ContractError(`map key ${String(key)} is not a str`);
    return key;
  },
});

function decodeWire(bytes) {
  return normaliseInts(decoder.decode(bytes));
}

function normaliseInts(v) {
  if (typeof v === "bigint") {
    return v >= BigInt(Number.MIN_SAFE_INTEGER) && v <= BigInt(Number.MAX_SAFE_INTEGER) ? Number(v) : v;
  }
  if (Array.isArray(v)) return v.map(normaliseInts);
  if (isPlainObject(v)) {
    const out = {};
    for (const [k, x] of Object.entries(v)) out[k] = normaliseInts(x);
    return out;
  }
  return v;
}

function isPlainObject(v) {
  if (v === null || typeof v !== "object" || Array.isArray(v) || ArrayBuffer.isView(v)) return false;
  const proto = Object.getPrototypeOf(v);
  return proto === Object.prototype || proto === null;
}

// ---------------------------------------------------------------- the schema as a type guide

function resolveRef(node, root) {
  const seen = new Set();
  let refName = null;
  while (node && typeof node === "object" && typeof node.$ref === "string") {
    if (seen.has(node.$ref)) throw new ContractError(`circular $ref ${node.$ref}`);
    seen.add(node.$ref);
    if (!node.$ref.startsWith("#/")) throw new ContractError(`$ref ${node.$ref} leaves the document`);
    refName = node.$ref.split("/").pop();
    let target = root;
    for (const part of node.$ref.slice(2).split("/")) {
      target = target?.[part.replace(/~1/g, "/").replace(/~0/g, "~")];
    }
    if (target === undefined) throw new ContractError(`$ref ${node.$ref} points at nothing`);
    node = target;
  }
  return { node, refName };
}

/** The kinds of JSON value a schema node admits: null boolean integer number string binary array object. */
function branchesOf(node, root) {
  const { node: n, refName } = resolveRef(node, root);
  if (n === true || n === undefined) return [{ node: {}, refName, kind: "any" }];
  const alts = n.anyOf ?? n.oneOf;
  if (alts) return alts.flatMap((a) => branchesOf(a, root));
  const types = Array.isArray(n.type) ? n.type : n.type !== undefined ? [n.type] : [];
  if (types.length === 0) {
    if (n.enum || n.const !== undefined) {
      const vals = n.enum ?? [n.const];
      const kinds = new Set(vals.map((v) => (v === null ? "null" : Number.isInteger(v) ? "integer" : typeof v === "number" ? "number" : typeof v)));
      return [...kinds].map((kind) => ({ node: n, refName, kind }));
    }
    return [{ node: n, refName, kind: "any" }];
  }
  return types.map((t) => ({ node: n, refName, kind: t === "string" && n.format === "binary" ? "binary" : t }));
}

/** What kind of value v is; `from` says whether bytes are Uint8Array (wire) or base64 text (json). */
function fits(kind, v, from) {
  switch (kind) {
    case "any":
      return true;
    case "null":
      return v === null;
    case "boolean":
      return typeof v === "boolean";
    case "integer":
      return (typeof v === "number" && Number.isInteger(v)) || typeof v === "bigint";
    case "number":
      return typeof v === "number" || typeof v === "bigint";
    case "string":
      return typeof v === "string";
    case "binary":
      return from === "wire" ? v instanceof Uint8Array : typeof v === "string";
    case "array":
      return Array.isArray(v);
    case "object":
      return isPlainObject(v);
    default:
      throw new ContractError(`schema type ${kind} is not handled`);
  }
}

function kindOfValue(v) {
  if (v === null) return "nil";
  if (v instanceof Uint8Array) return "bin";
  if (Array.isArray(v)) return "array";
  if (typeof v === "number") return Number.isInteger(v) ? "integer" : "float";
  return typeof v;
}

/**
 * Build the value the wire carries, typed for WireEncoder, from a decoded message (from="wire")
 * or from its JSON vector (from="json"). `order` is the parallel decoded golden value, whose maps
 * give the key order; without it the schema's `properties` order is used.
 * Also runs the checks the schema cannot express (NDArray length, Image body).
 */
function toWire(v, schemaNode, root, from, order, where, notes) {
  const branches = branchesOf(schemaNode, root).filter((b) => fits(b.kind, v, from));
  if (branches.length === 0) {
    const admitted = branchesOf(schemaNode, root).map((b) => b.kind).join(" | ");
    throw new ContractError(`${where || "(top)"}: a ${kindOfValue(v)} where the schema admits ${admitted}`);
  }
  // integer and number both admit an integral value; integer wins only if number is absent
  const kinds = new Set(branches.map((b) => b.kind));
  let b = branches[0];
  if (kinds.size > 1) {
    if (kinds.has("integer") && kinds.has("number") && kinds.size === 2) {
      throw new ContractError(`${where}: the schema admits integer and number here; the wire type of ${v} is ambiguous`);
    }
    const objects = branches.filter((x) => x.kind === "object");
    if (objects.length > 1) throw new ContractError(`${where}: more than one object branch fits; cannot tell which model this is`);
    b = branches.find((x) => x.kind !== "any") ?? b;
  }
  const n = b.node;
  switch (b.kind) {
    case "null":
      return null;
    case "boolean":
    case "string":
      return v;
    case "integer":
      return v;
    case "number":
      if (typeof v === "bigint") throw new ContractError(`${where}: an integer beyond 2^53 where the schema says number`);
      return new F64(v);
    case "binary":
      if (from === "wire") return v;
      if (!BASE64.test(v)) throw new ContractError(`${where}: not standard padded base64`);
      return new Uint8Array(Buffer.from(v, "base64"));
    case "array": {
      const prefix = n.prefixItems ?? [];
      return v.map((x, i) => toWire(x, i < prefix.length ? prefix[i] : n.items ?? true, root, from, Array.isArray(order) ? order[i] : undefined, `${where}${where ? "." : ""}${i}`, notes));
    }
    case "object": {
      const props = n.properties ?? {};
      let keys = Object.keys(v);
      const orderKeys = isPlainObject(order) ? Object.keys(order) : null;
      if (orderKeys && orderKeys.length === keys.length && orderKeys.every((k) => k in v)) {
        keys = orderKeys;
      } else {
        keys = [...Object.keys(props).filter((k) => k in v), ...keys.filter((k) => !(k in props))];
      }
      for (const k of Object.keys(props)) {
        if (!(k in v)) notes.add(`${where || "(top)"}: field '${k}' absent (the Python encoder always writes every field)`);
      }
      const out = {};
      for (const k of keys) {
        const sub = k in props ? props[k] : n.additionalProperties === false ? false : n.additionalProperties ?? true;
        if (sub === false) throw new ContractError(`${where}${where ? "." : ""}${k}: unknown field`);
        out[k] = toWire(v[k], sub, root, from, isPlainObject(order) ? order[k] : undefined, `${where}${where ? "." : ""}${k}`, notes);
      }
      semanticChecks(b.refName, out, where);
      return out;
    }
    case "any":
      throw new ContractError(`${where}: the schema leaves this value untyped; its wire type is ambiguous`);
    default:
      throw new ContractError(`${where}: unhandled kind ${b.kind}`);
  }
}

/** The rule the JSON Schema cannot state (a pydantic model validator), as docs/protocol.md gives it. */
function semanticChecks(refName, obj, where) {
  if (refName === "NDArray") {
    const count = obj.shape.reduce((a, x) => a * Number(x), 1);
    const need = count * ITEMSIZE[obj.dtype];
    if (obj.data.length !== need) {
      throw new ContractError(`${where}: NDArray data holds ${obj.data.length} bytes, shape ${JSON.stringify(obj.shape)} ${obj.dtype} needs ${need}`);
    }
  }
}

/** The JSON form of a decoded message: bin -> base64, as protocol/export.py writes <Model>.json. */
function jsonForm(v) {
  if (v instanceof Uint8Array) return Buffer.from(v.buffer, v.byteOffset, v.byteLength).toString("base64");
  if (typeof v === "bigint") return Number(v); // only beyond 2^53; ajv cannot compare it exactly
  if (Array.isArray(v)) return v.map(jsonForm);
  if (isPlainObject(v)) {
    const out = {};
    for (const [k, x] of Object.entries(v)) out[k] = jsonForm(x);
    return out;
  }
  return v;
}

function encodeTyped(typed) {
  return encoder.encode(typed);
}

function firstDiff(a, b) {
  const n = Math.min(a.length, b.length);
  for (let i = 0; i < n; i++) if (a[i] !== b[i]) return i;
  return a.length === b.length ? -1 : n;
}

function bytesEqual(a, b) {
  return a.length === b.length && firstDiff(a, b) === -1;
}

// ---------------------------------------------------------------- mutations the validator must refuse

function clone(v) {
  return structuredClone(v);
}

const WRONG = { boolean: true, string: "x", number: 1.5, array: [], object: {} };

function wrongValueFor(schemaNode, root) {
  const kinds = new Set(branchesOf(schemaNode, root).map((b) => b.kind));
  if (kinds.has("any")) return undefined;
  for (const [kind, value] of Object.entries(WRONG)) {
    const admitted = kinds.has(kind) || (kind === "string" && kinds.has("binary"));
    if (!admitted) return value;
  }
  return undefined;
}

/** A path (list of keys) to the first nested object in v, with its resolved schema. */
function firstNestedObject(v, schemaNode, root, path = []) {
  const branches = branchesOf(schemaNode, root).filter((b) => fits(b.kind, v, "json"));
  const b = branches[0];
  if (!b) return null;
  if (b.kind === "object" && isPlainObject(v)) {
    if (path.length > 0 && b.node.additionalProperties === false) return path;
    for (const [k, x] of Object.entries(v)) {
      const found = firstNestedObject(x, b.node.properties?.[k] ?? true, root, [...path, k]);
      if (found) return found;
    }
  } else if (b.kind === "array" && Array.isArray(v)) {
    const prefix = b.node.prefixItems ?? [];
    for (let i = 0; i < v.length; i++) {
      const found = firstNestedObject(v[i], i < prefix.length ? prefix[i] : b.node.items ?? true, root, [...path, i]);
      if (found) return found;
    }
  }
  return null;
}

/** Paths to binary fields that hold bytes (not null). */
function binaryPaths(v, schemaNode, root, path = [], out = []) {
  const branches = branchesOf(schemaNode, root).filter((b) => fits(b.kind, v, "wire"));
  const b = branches.find((x) => x.kind !== "null") ?? branches[0];
  if (!b) return out;
  if (b.kind === "binary") out.push(path);
  else if (b.kind === "object" && isPlainObject(v)) {
    for (const [k, x] of Object.entries(v)) binaryPaths(x, b.node.properties?.[k] ?? true, root, [...path, k], out);
  } else if (b.kind === "array" && Array.isArray(v)) {
    const prefix = b.node.prefixItems ?? [];
    v.forEach((x, i) => binaryPaths(x, i < prefix.length ? prefix[i] : b.node.items ?? true, root, [...path, i], out));
  }
  return out;
}

/** Paths to the Image values in v (their one-body rule is the schema's own, a oneOf). */
function imagePaths(v, schemaNode, root, path = [], out = []) {
  const branches = branchesOf(schemaNode, root).filter((b) => fits(b.kind, v, "json"));
  const b = branches.find((x) => x.kind !== "null") ?? branches[0];
  if (!b) return out;
  if (b.kind === "object" && isPlainObject(v)) {
    if (b.refName === "Image") out.push(path);
    for (const [k, x] of Object.entries(v)) imagePaths(x, b.node.properties?.[k] ?? true, root, [...path, k], out);
  } else if (b.kind === "array" && Array.isArray(v)) {
    const prefix = b.node.prefixItems ?? [];
    v.forEach((x, i) => imagePaths(x, i < prefix.length ? prefix[i] : b.node.items ?? true, root, [...path, i], out));
  }
  return out;
}

function setAt(obj, path, value) {
  let o = obj;
  for (const k of path.slice(0, -1)) o = o[k];
  o[path[path.length - 1]] = value;
}

function getAt(obj, path) {
  return path.reduce((o, k) => o[k], obj);
}

/** [label, kind, message]: kind "json" goes to ajv, kind "wire" to the wire-type walk. */
function mutations(model, schema, json, wire) {
  const out = [];
  out.push(["unknown top-level field", "json", { ...clone(json), zz_not_a_field: 1 }]);
  out.push(["schema_version as a str", "json", { ...clone(json), schema_version: "1" }]);
  out.push(["schema_version as a float", "json", { ...clone(json), schema_version: 1.5 }]);
  const required = schema.required ?? [];
  for (const k of [required.find((r) => r !== "schema_version"), "schema_version"]) {
    if (k === undefined || !required.includes(k)) continue;
    const m = clone(json);
    delete m[k];
    out.push([`required '${k}' missing`, "json", m]);
  }
  for (const [k, sub] of Object.entries(schema.properties ?? {})) {
    if (k === "schema_version") continue;
    const bad = wrongValueFor(sub, schema);
    if (bad !== undefined) {
      out.push([`'${k}' of a wrong type (${kindOfValue(bad)})`, "json", { ...clone(json), [k]: bad }]);
      break;
    }
  }
  const nested = firstNestedObject(json, schema, schema);
  if (nested) {
    const m = clone(json);
    setAt(m, [...nested, "zz_not_a_field"], 1);
    out.push([`unknown field in ${nested.join(".")}`, "json", m]);
  }
  const images = imagePaths(json, schema, schema);
  if (images.length > 0) {
    const p = images[0];
    const image = getAt(json, p);
    const both = clone(json);
    setAt(both, p, { ...image, array: image.array ?? { dtype: "uint8", shape: [1, 1, 3], data: "AAAA" }, png: image.png ?? "iVBORw==" });
    out.push([`${p.join(".")} with both bodies`, "json", both]);
    const none = clone(json);
    setAt(none, p, { ...image, array: null, png: null });
    out.push([`${p.join(".")} with no body`, "json", none]);
  }
  const bins = binaryPaths(wire, schema, schema);
  if (bins.length > 0) {
    const p = bins[0];
    const m = clone(json);
    setAt(m, p, "not base64!");
    out.push([`${p.join(".")} not base64`, "json", m]);
    const w = clone(wire);
    setAt(w, p, Buffer.from(getAt(wire, p)).toString("base64"));
    out.push([`${p.join(".")} as a msgpack str, not bin`, "wire", w]);
  }
  return out;
}

// ---------------------------------------------------------------- run

function main() {
  const t0 = performance.now();
  const ajv = new Ajv2020({ strict: true, allErrors: true, validateFormats: true });
  ajv.addFormat("binary", { type: "string", validate: (s) => BASE64.test(s) });

  const index = JSON.parse(readFileSync(join(SCHEMA_DIR, "index.json"), "utf8"));
  const schemaFiles = readdirSync(SCHEMA_DIR).filter((f) => f.endsWith(".json") && f !== "index.json").sort();
  const vectorModels = [...new Set(readdirSync(VECTOR_DIR).filter((f) => /\.(msgpack|json)$/.test(f)).map((f) => f.replace(/\.(msgpack|json)$/, "")))].sort();
  const models = [...new Set([...schemaFiles.map((f) => f.replace(/\.json$/, "")), ...vectorModels])].sort();
  const width = Math.max(...models.map((m) => m.length));

  let passed = 0;
  let failed = 0;
  let schemaOrderMatches = 0;
  let vectorsSeen = 0;
  const notes = new Set();

  // the endpoint index: every schema it names exists, and the schema_version agrees
  {
    const problems = [];
    for (const ep of index.endpoints ?? []) {
      for (const role of ["request", "reply", "error"]) {
        if (ep[role] && !schemaFiles.includes(ep[role])) problems.push(`${ep.key} ${role} ${ep[role]} has no schema file`);
      }
    }
    if (!Number.isInteger(index.schema_version)) problems.push("index.json has no integer schema_version");
    const line = `${problems.length ? "FAIL" : "PASS"}  ${"index.json".padEnd(width)}  ${(index.endpoints ?? []).length} endpoints, every schema they name exists, schema_version ${index.schema_version}`;
    console.log(problems.length ? `${line}: ${problems.join("; ")}` : line);
    problems.length ? failed++ : passed++;
  }

  for (const model of models) {
    const label = model.padEnd(width);
    try {
      const schemaPath = join(SCHEMA_DIR, `${model}.json`);
      const binPath = join(VECTOR_DIR, `${model}.msgpack`);
      const jsonPath = join(VECTOR_DIR, `${model}.json`);
      for (const p of [schemaPath, binPath, jsonPath]) {
        if (!existsSync(p)) throw new ContractError(`${p.slice(PROTOCOL.length + 1)} is missing`);
      }
      const schema = JSON.parse(readFileSync(schemaPath, "utf8"));
      const golden = new Uint8Array(readFileSync(binPath));
      const jsonVector = JSON.parse(readFileSync(jsonPath, "utf8"));
      const validate = ajv.compile(schema);
      vectorsSeen++;

      // 1-2: decode, and the wire types against the schema (bin exactly at format: binary)
      const wire = decodeWire(golden);
      if (!isPlainObject(wire)) throw new ContractError(`decodes to a ${kindOfValue(wire)}, not a map`);
      const modelNotes = new Set();
      const typedFromWire = toWire(wire, schema, schema, "wire", wire, "", modelNotes);

      // 3: JSON form, schema, JSON vector
      const json = jsonForm(wire);
      if (!validate(json)) throw new ContractError(`schema rejects the vector: ${ajv.errorsText(validate.errors)}`);
      if (json.schema_version !== index.schema_version) throw new ContractError(`schema_version ${json.schema_version}, index.json says ${index.schema_version}`);
      if (!isDeepStrictEqual(json, jsonVector)) throw new ContractError(`decoded message differs from vectors/${model}.json`);

      // 4: re-encode, from the decoded message and from the JSON vector
      const fromWire = encodeTyped(typedFromWire);
      const typedFromJson = toWire(jsonVector, schema, schema, "json", wire, "", modelNotes);
      const fromJson = encodeTyped(typedFromJson);
      for (const [what, bytes] of [["re-encoded from the msgpack", fromWire], ["encoded from the JSON vector", fromJson]]) {
        if (!bytesEqual(bytes, golden)) {
          const at = firstDiff(bytes, golden);
          throw new ContractError(`${what}: ${bytes.length} bytes vs ${golden.length} golden, first difference at byte ${at} (0x${bytes[at]?.toString(16)} vs 0x${golden[at]?.toString(16)})`);
        }
      }
      // diagnostic: keys in the schema file's property order instead of the golden order
      const bySchemaOrder = encodeTyped(toWire(jsonVector, schema, schema, "json", undefined, "", new Set()));
      if (bytesEqual(bySchemaOrder, golden)) schemaOrderMatches++;
      for (const n of modelNotes) notes.add(`${model}: ${n}`);

      // 6: the validator bites
      const muts = mutations(model, schema, json, wire);
      const accepted = [];
      for (const [what, kind, msg] of muts) {
        let refused;
        if (kind === "json") refused = !validate(msg);
        else {
          try {
            toWire(msg, schema, schema, "wire", undefined, "", new Set());
            refused = false;
          } catch (e) {
            if (!(e instanceof ContractError)) throw e;
            refused = true;
          }
        }
        if (!refused) accepted.push(what);
      }
      if (accepted.length) throw new ContractError(`mutations accepted: ${accepted.join("; ")}`);

      console.log(`PASS  ${label}  ${String(golden.length).padStart(5)} B  schema ok, = .json, bytes identical (from msgpack and from JSON), ${muts.length}/${muts.length} mutations refused`);
      passed++;
    } catch (e) {
      const why = e instanceof ContractError ? e.message : `${e?.name ?? "Error"}: ${e?.message ?? e}`;
      console.log(`FAIL  ${label}  ${why}`);
      failed++;
    }
  }

  // 7: the refused vectors (strict wire types): each payload breaks its schema, in its JSON form
  // (ajv, naming the field) or on the wire (a msgpack float where the schema says integer: the
  // re-encoding by the schema's types differs from the bytes)
  {
    const refusedDir = join(VECTOR_DIR, "refused");
    const problems = [];
    let cases = [];
    if (existsSync(join(refusedDir, "index.json"))) {
      cases = JSON.parse(readFileSync(join(refusedDir, "index.json"), "utf8")).refused ?? [];
      for (const c of cases) {
        const schema = JSON.parse(readFileSync(join(SCHEMA_DIR, `${c.model}.json`), "utf8"));
        const validate = ajv.getSchema(`${c.model}.json`) ?? ajv.compile(schema);
        const bytes = new Uint8Array(readFileSync(join(refusedDir, c.file)));
        const wire = decodeWire(bytes);
        const pointer = "/" + c.field.split(".").join("/");
        let refusedBy = null;
        if (!validate(jsonForm(wire))) {
          // a missing field is reported at its parent, naming it
          const at = (e) => (e.keyword === "required" ? `${e.instancePath}/${e.params.missingProperty}` : e.instancePath);
          refusedBy = validate.errors.some((e) => at(e) === pointer) ? "schema" : null;
          if (!refusedBy) problems.push(`${c.file}: refused, but not at ${pointer}: ${ajv.errorsText(validate.errors)}`);
        } else {
          try {
            if (!bytesEqual(encodeTyped(toWire(wire, schema, schema, "wire", wire, "", new Set())), bytes)) refusedBy = "wire";
          } catch (e) {
            if (!(e instanceof ContractError)) throw e;
            refusedBy = "wire";
          }
          if (!refusedBy) problems.push(`${c.file}: accepted`);
        }
      }
    } else {
      problems.push("vectors/refused/index.json is missing");
    }
    const line = `${problems.length ? "FAIL" : "PASS"}  ${"refused".padEnd(width)}  ${cases.length} payloads of a wrong wire type, every one refused at its field`;
    console.log(problems.length ? `${line}: ${problems.join("; ")}` : line);
    problems.length ? failed++ : passed++;
  }

  for (const n of notes) console.log(`note  ${n}`);
  const orderLine = `the schema files' property order reproduces the key order of ${schemaOrderMatches} of ${vectorsSeen} vectors`;
  if (schemaOrderMatches === vectorsSeen) {
    console.log(`PASS  key order           ${orderLine}`);
    passed++;
  } else {
    console.log(`FAIL  key order           ${orderLine}`);
    failed++;
  }
  console.log(`note  ${((performance.now() - t0) / 1000).toFixed(2)} s, node ${process.version}`);
  console.log(`${passed} passed, ${failed} failed`);
  process.exitCode = failed ? 1 : 0;
}

main();
