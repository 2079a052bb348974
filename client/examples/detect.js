#!/usr/bin/env node
// A dependency-free Node.js client of the vgiga REST API (Node >= 18, built-in modules only).
//
//   node client/examples/detect.js [--server URL] [--json] [--max-grasps N] [--seed S]
//        [--num-samples N] [--min-quality Q] [--temperature T] [--model NAME]
//        [--version V] TSDF.npy
//
// TSDF.npy: a (40, 40, 40) float32 grid in the wire encoding (docs/api.md). The file is
// sent as is (Content-Type: application/x-npy); the other options become query
// parameters. Prints the ranked grasps (position in m, orientation as x, y, z, w).
"use strict";

const fs = require("fs");
const http = require("http");
const https = require("https");

const FIELDS = {
  "--max-grasps": "max_grasps", "--seed": "seed", "--num-samples": "num_samples",
  "--min-quality": "min_quality", "--temperature": "temperature", "--model": "model",
  "--version": "version",
};

function parseArgs(argv) {
  const opts = { server: process.env.VGIGA_SERVER || "http://localhost:8000", json: false,
                 query: new URLSearchParams(), file: null };
  for (let i = 0; i < argv.length; i++) {
    const a = argv[i];
    if (a === "--server") opts.server = argv[++i];
    else if (a === "--json") opts.json = true;
    else if (a in FIELDS) opts.query.set(FIELDS[a], argv[++i]);
    else if (a.startsWith("--")) throw new Error(`unknown option ${a}`);
    else opts.file = a;
  }
  if (!opts.file) throw new Error("usage: detect.js [options] TSDF.npy");
  return opts;
}

function post(url, body, headers) {
  const lib = url.protocol === "https:" ? https : http;
  return new Promise((resolve, reject) => {
    const req = lib.request(url, { method: "POST", headers }, (res) => {
      const chunks = [];
      res.on("data", (c) => chunks.push(c));
      res.on("end", () => resolve({ status: res.statusCode,
                                    body: Buffer.concat(chunks).toString("utf8") }));
    });
    req.on("error", reject);
    req.end(body);
  });
}

function fmt(x, digits = 4) {
  return x === null ? "-" : x.toFixed(digits).padStart(digits + 4);
}

async function main() {
  const opts = parseArgs(process.argv.slice(2));
  const body = fs.readFileSync(opts.file);
  const url = new URL(`/detect?${opts.query}`, opts.server);
  const res = await post(url, body, { "Content-Type": "application/x-npy",
                                      "Content-Length": body.length });
  const out = JSON.parse(res.body);
  if (res.status !== 200) {
    const e = out.error || {};
    console.error(`error: ${e.code || res.status}: ${e.message || res.body}`);
    process.exit(1);
  }
  if (opts.json) {
    console.log(JSON.stringify(out, null, 2));
    return;
  }
  const m = out.model;
  console.log(`model ${m.name} version ${m.version}, ${out.grasps.length} grasps, ` +
              `${out.timing_ms.total.toFixed(1)} ms`);
  out.grasps.forEach((g, i) => {
    const p = g.pose.position, q = g.pose.orientation;
    console.log(`${String(i).padStart(3)} q=${g.quality.toFixed(4)} ` +
                `pos=(${fmt(p.x)}, ${fmt(p.y)}, ${fmt(p.z)}) ` +
                `quat=(${fmt(q.x)}, ${fmt(q.y)}, ${fmt(q.z)}, ${fmt(q.w)}) width=${fmt(g.width)}`);
  });
}

main().catch((err) => {
  console.error(`error: ${err.message}`);
  process.exit(1);
});
