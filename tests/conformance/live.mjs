// The wire contract against a live service, from the schema alone (issue 18).
//
// For every query endpoint of protocol/schema/index.json that the running service answers, this
// script builds the smallest request the schema admits -- its REQUIRED fields only, each at the
// first value its schema allows -- encodes it with @msgpack/msgpack, sends it, and requires:
//   - a reply: it validates against the endpoint's reply schema (ajv, strict);
//   - or an error reply: it validates against ErrorReply.json, and it does not complain about a
//     field the request left out because the schema said it could (a "required" that drifted
//     from what the service needs) or about schema_version. A refusal of a value the schema
//     cannot judge (an array's dtype or shape, an unknown episode) is the service reading the
//     message, and passes.
// Zenoh itself goes through zenoh_pipe.py (no Node.js Zenoh client reaches these routers): bytes
// in, bytes out. Arguments: --connect tcp/127.0.0.1:PORT --prefix P --service sim --workspace W.
// One line per endpoint, then `N passed, N failed`; the exit status is 1 on any failure.

import { readFileSync } from "node:fs";
import { dirname, join, resolve } from "node:path";
import { fileURLToPath } from "node:url";
import { spawn } from "node:child_process";
import { createInterface } from "node:readline";
import { parseArgs } from "node:util";
import { Buffer } from "node:buffer";
import Ajv2020Module from "ajv/dist/2020.js";
import { decode, encode } from "@msgpack/msgpack";

const Ajv2020 = Ajv2020Module.default ?? Ajv2020Module;
const HERE = dirname(fileURLToPath(import.meta.url));
// CONFORMANCE_PROTOCOL_DIR points the check at another copy of protocol/ (to test the check itself)
const SCHEMA_DIR = join(resolve(process.env.CONFORMANCE_PROTOCOL_DIR ?? join(HERE, "..", "..", "protocol")), "schema");
const BASE64 = /^(?:[A-Za-z0-9+/]{4})*(?:[A-Za-z0-9+/]{2}==|[A-Za-z0-9+/]{3}=)?$/;

const { values: args } = parseArgs({
  options: {
    connect: { type: "string" },
    prefix: { type: "string", default: "lmdpgn" },
    service: { type: "string", default: "sim" },
    workspace: { type: "string", default: "apartment" },
    python: { type: "string", default: "python3" },
  },
});

// ---------------------------------------------------------------- the smallest admitted message

function deref(node, root) {
  while (node && node.$ref) node = node.$ref.slice(2).split("/").reduce((o, k) => o[k], root);
  return node;
}

/** The first value a schema node admits, with only the required fields of every object. */
function smallest(node, root) {
  node = deref(node, root);
  if (node.const !== undefined) return node.const;
  if (node.enum) return node.enum[0];
  const alts = node.anyOf ?? node.oneOf;
  if (alts) return smallest(alts.find((a) => deref(a, root).type !== "null") ?? alts[0], root);
  switch (node.type) {
    case "object": {
      const out = {};
      for (const k of node.required ?? []) out[k] = smallest(node.properties[k], root);
      return out;
    }
    case "array":
      return [...(node.prefixItems ?? []).map((x) => smallest(x, root)),
        ...Array.from({ length: Math.max(0, (node.minItems ?? 0) - (node.prefixItems ?? []).length) }, () => smallest(node.items ?? {}, root))];
    case "integer":
      return node.minimum ?? (node.exclusiveMinimum !== undefined ? node.exclusiveMinimum + 1 : 0);
    case "number":
      return node.minimum ?? 0;
    case "boolean":
      return false;
    case "string":
      return node.format === "binary" ? new Uint8Array(0) : "a".repeat(Math.max(1, node.minLength ?? 1));
    case "null":
      return null;
    default:
      throw new Error(`no smallest value for ${JSON.stringify(node).slice(0, 80)}`);
  }
}

function jsonForm(v) {
  if (v instanceof Uint8Array) return Buffer.from(v.buffer, v.byteOffset, v.byteLength).toString("base64");
  if (typeof v === "bigint") return Number(v);
  if (Array.isArray(v)) return v.map(jsonForm);
  if (v !== null && typeof v === "object") return Object.fromEntries(Object.entries(v).map(([k, x]) => [k, jsonForm(x)]));
  return v;
}

// ---------------------------------------------------------------- the pipe

function openPipe() {
  const child = spawn(args.python, [join(HERE, "zenoh_pipe.py"), "--connect", args.connect], { stdio: ["pipe", "pipe", "inherit"] });
  const lines = createInterface({ input: child.stdout })[Symbol.asyncIterator]();
  return {
    async ask(msg) {
      child.stdin.write(JSON.stringify(msg) + "\n");
      const { value, done } = await lines.next();
      if (done) throw new Error("zenoh_pipe.py ended");
      return JSON.parse(value);
    },
    close() {
      child.stdin.end();
    },
  };
}

// ---------------------------------------------------------------- run

async function main() {
  const ajv = new Ajv2020({ strict: true, allErrors: true, validateFormats: true });
  ajv.addFormat("binary", { type: "string", validate: (s) => BASE64.test(s) });
  const schema = (file) => JSON.parse(readFileSync(join(SCHEMA_DIR, file), "utf8"));
  const validator = (file) => ajv.getSchema(file) ?? ajv.compile(schema(file));
  const index = schema("index.json");
  const pipe = openPipe();
  let passed = 0;
  let failed = 0;
  const report = (ok, what, why) => {
    console.log(`${ok ? "PASS" : "FAIL"}  ${what.padEnd(44)}  ${why}`);
    ok ? passed++ : failed++;
  };
  try {
    const token = `${args.prefix}/alive/${args.service}/*`;
    const live = (await pipe.ask({ alive: token, timeout: 60 })).alive;
    if (live.length === 0) throw new Error(`no ${token} within 60 s`);
    const params = { service: args.service, instance: live[0].split("/").pop(), workspace: args.workspace };
    const served = index.endpoints.filter((ep) => ep.kind === "query" && ep.available &&
      (ep.key.startsWith(`lmdpgn/${args.service}/`) || ep.key === "lmdpgn/{service}/{instance}/health"));
    for (const ep of served) {
      const key = ep.key.replace(/^lmdpgn\//, `${args.prefix}/`).replace(/\{(\w+)\}/g, (_, p) => params[p]);
      const request = smallest(schema(ep.request), schema(ep.request));
      const what = `${ep.request} -> ${ep.key.replace(/^lmdpgn\//, "")}`;
      const answer = await pipe.ask({ get: key, payload: Buffer.from(encode(request)).toString("base64"), timeout: 30 });
      if (answer.none) {
        report(false, what, "no reply");
      } else if (answer.ok) {
        const reply = jsonForm(decode(Buffer.from(answer.ok, "base64"), { useBigInt64: true }));
        const validate = validator(ep.reply);
        report(validate(reply), what, validate(reply) ? `answered, the reply fits ${ep.reply}` : `the reply breaks ${ep.reply}: ${ajv.errorsText(validate.errors)}`);
      } else {
        const err = jsonForm(decode(Buffer.from(answer.err, "base64"), { useBigInt64: true }));
        const validate = validator("ErrorReply.json");
        const left = err.field && !(err.field.split(".")[0] in request);
        if (!validate(err)) report(false, what, `the error breaks ErrorReply.json: ${ajv.errorsText(validate.errors)}`);
        else if (err.field === "schema_version" || left) report(false, what, `refused for a field the schema lets it leave out: ${err.code} ${err.field}: ${err.message}`);
        else report(true, what, `read, and refused a value the schema cannot judge: ${err.code} ${err.field ?? ""}`);
      }
    }
    if (served.length === 0) report(false, args.service, "index.json lists no endpoint of it");
  } catch (e) {
    report(false, "live mesh", e?.message ?? String(e));
  } finally {
    pipe.close();
  }
  console.log(`${passed} passed, ${failed} failed`);
  process.exitCode = failed ? 1 : 0;
}

await main();
