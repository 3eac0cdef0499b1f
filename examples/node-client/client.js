#!/usr/bin/env node
// A Node.js client of mocap.query.v1.MotionSearch (grpc-js + proto-loader), with NO deadline
// on any call (grpc-js's default): the service gives such calls its default timeout.
//
//   node client.js ADDRESS FILE.amc FILE.asf [--learned QUERY.json] [--proto-dir DIR]
//
// It checks health, lists motions, ingests FILE.amc with its skeleton as a stream, streams
// the new document's poses, searches with a piece of it as the example, with --learned also
// runs the learned query QUERY.json (what `mocap learn` writes, sent as its text), and
// decodes a typed error (grpc-status-details-bin -> google.rpc.Status ->
// google.rpc.ErrorInfo). Each step prints one JSON line {"step": ..., ...}; a failure prints
// {"step": ..., "error": ...} and exits 1. DIR is the repository's proto/ folder (default:
// ../../proto from this file).
"use strict";

const fs = require("fs");
const path = require("path");
const crypto = require("crypto");
const grpc = require("@grpc/grpc-js");
const protoLoader = require("@grpc/proto-loader");
const protobuf = require("protobufjs");

function parseArgs(argv) {
  const args = argv.slice(2);
  const option = (name) => {
    const k = args.indexOf(name);
    if (k < 0) return null;
    const value = args[k + 1];
    args.splice(k, 2);
    return value;
  };
  const dir = option("--proto-dir");
  const protoDir = dir ? path.resolve(dir) : path.resolve(__dirname, "..", "..", "proto");
  const learned = option("--learned");
  if (args.length !== 3) {
    console.error("usage: node client.js ADDRESS FILE.amc FILE.asf [--learned QUERY.json] " +
                  "[--proto-dir DIR]");
    process.exit(2);
  }
  return { address: args[0], amc: args[1], asf: args[2], learned, protoDir };
}

function load(protoDir) {
  const includeDirs = [protoDir, path.join(protoDir, "third_party")];
  const opts = { keepCase: true, longs: String, enums: String, defaults: true, oneofs: true,
                 includeDirs };
  const def = protoLoader.loadSync(
    ["mocap/query/v1/query.proto", "grpc/health/v1/health.proto"], opts);
  const pkg = grpc.loadPackageDefinition(def);
  // google.rpc.Status and ErrorInfo, to decode the rich error of a failed call
  const root = new protobuf.Root();
  root.resolvePath = (_origin, target) => {
    for (const dir of includeDirs) {
      const p = path.join(dir, target);
      if (fs.existsSync(p)) return p;
    }
    return target; // google/protobuf/*.proto: protobufjs has them built in
  };
  root.loadSync(["google/rpc/status.proto", "google/rpc/error_details.proto"]);
  return { pkg, Status: root.lookupType("google.rpc.Status"),
           ErrorInfo: root.lookupType("google.rpc.ErrorInfo") };
}

// A unary call as a promise; no deadline is set on purpose.
function unary(client, method, request) {
  return new Promise((resolve, reject) => {
    client[method](request, (err, resp) => (err ? reject(err) : resolve(resp)));
  });
}

// The ErrorInfo of a failed call, from its grpc-status-details-bin trailer.
function errorInfo(err, types) {
  const raw = err.metadata && err.metadata.get("grpc-status-details-bin");
  if (!raw || raw.length === 0) return null;
  const status = types.Status.decode(raw[0]);
  for (const any of status.details) {
    if (any.type_url.endsWith("/google.rpc.ErrorInfo")) {
      const info = types.ErrorInfo.decode(any.value);
      return { code: status.code, message: status.message, reason: info.reason,
               domain: info.domain, metadata: info.metadata };
    }
  }
  return null;
}

function emit(obj) {
  process.stdout.write(JSON.stringify(obj) + "\n");
}

async function main() {
  const { address, amc, asf, learned, protoDir } = parseArgs(process.argv);
  const types = load(protoDir);
  const creds = grpc.credentials.createInsecure();
  const health = new types.pkg.grpc.health.v1.Health(address, creds);
  const search = new types.pkg.mocap.query.v1.MotionSearch(address, creds);
  let step = "health";
  try {
    const h = await unary(health, "Check", { service: "" });
    emit({ step, status: h.status });

    step = "list";
    const listed = await unary(search, "ListMotions", { page_size: 100 });
    emit({ step, documents: listed.documents.length, missing: listed.missing_shards });

    step = "ingest";
    const data = fs.readFileSync(amc);
    const skeleton = fs.readFileSync(asf);
    const ingested = await new Promise((resolve, reject) => {
      const call = search.IngestMotion((err, resp) => (err ? reject(err) : resolve(resp)));
      call.write({ header: { path: path.basename(amc), size: data.length,
                             content_sha256: crypto.createHash("sha256").update(data).digest("hex"),
                             skeleton, skeleton_name: path.basename(asf) } });
      const CHUNK = 256 * 1024;
      for (let k = 0; k < data.length; k += CHUNK) call.write({ chunk: data.subarray(k, k + CHUNK) });
      call.end();
    });
    const doc = ingested.result.document.doc;
    emit({ step, outcome: ingested.result.outcome, doc, shard: ingested.shard,
           frames: ingested.result.document.n_frames });

    step = "poses";
    const frames = await new Promise((resolve, reject) => {
      let n = 0;
      const call = search.StreamPoses({ doc, chunk_frames: 100 });
      call.on("data", (msg) => { n += msg.poses.n_frames; });
      call.on("error", reject);
      call.on("end", () => resolve(n));
    });
    emit({ step, frames });

    step = "search";
    const found = await unary(search, "SearchMotions", {
      example: { doc, start_s: 1.3, end_s: 2.4 },
      query: { leaf: { index: "lower", features: ["F3", "F4"] } },
      rank: true, limit: 10,
      shard_timeout_s: Infinity, // not finite: the service's configured shard timeout
    });
    emit({ step, hits: found.hits.length, docs: found.hits.map((x) => x.doc),
           missing: found.missing_shards });

    if (learned) {
      // the file's text as it is: its own limit and collapse apply (no SPEC fields beside it)
      step = "learned";
      const got = await unary(search, "SearchMotions", {
        learned_query: fs.readFileSync(learned, "utf8"),
      });
      emit({ step, total: Number(got.total_hits),
             hits: got.hits.map((x) => [x.doc, x.start_frame, x.end_frame, x.cost]) });
    }

    step = "error";
    try {
      await unary(search, "SearchMotions", {
        example: { doc }, query: { leaf: { index: "lower", features: ["F999"] } },
      });
      emit({ step, error: "a search with an unknown feature succeeded" });
      process.exit(1);
    } catch (err) {
      const info = errorInfo(err, types);
      emit({ step, grpc_code: grpc.status[err.code], info });
    }
  } catch (err) {
    emit({ step, error: String(err.message || err), code: err.code,
           info: err.metadata ? errorInfo(err, types) : null });
    process.exit(1);
  } finally {
    health.close();
    search.close();
  }
}

main();
