// The web UI's API types, generated from the ground station's OpenAPI
// document (`rowpilot-gcs openapi`) by openapi-typescript into
// src/api.gen.ts. `node scripts/api-types.mjs` writes the file;
// `--check` fails when the file is not what the server's document gives
// (run by `npm test`, so a change to the server's types that the UI has not
// taken up fails the tests).

import { execFileSync } from "node:child_process";
import fs from "node:fs";
import os from "node:os";
import path from "node:path";
import { fileURLToPath } from "node:url";

const WEB = path.join(path.dirname(fileURLToPath(import.meta.url)), "..");
const GCS = process.env.ROWPILOT_GCS ?? path.join(WEB, "..", "target", "debug", "rowpilot-gcs");
const OUT = path.join(WEB, "src", "api.gen.ts");

const check = process.argv.includes("--check");
if (!fs.existsSync(GCS)) {
  console.error(`${GCS} is missing: build it first with \`cargo build --workspace --bins\` (in the repository root).`);
  process.exit(1);
}
const dir = fs.mkdtempSync(path.join(os.tmpdir(), "rowpilot-api-"));
const doc = path.join(dir, "openapi.json");
const gen = path.join(dir, "api.gen.ts");
fs.writeFileSync(doc, execFileSync(GCS, ["openapi"]));
// Request fields with a default may be left out; fixed-length arrays
// ([f64; 2] in the server) become tuples.
execFileSync(
  path.join(WEB, "node_modules", ".bin", "openapi-typescript"),
  [doc, "--default-non-nullable", "false", "--array-length", "-o", gen],
  { stdio: ["ignore", "ignore", "inherit"] },
);
const fresh = fs.readFileSync(gen, "utf8");
fs.rmSync(dir, { recursive: true });
if (check) {
  const current = fs.existsSync(OUT) ? fs.readFileSync(OUT, "utf8") : "";
  if (current !== fresh) {
    console.error("src/api.gen.ts is not what the server's OpenAPI document gives: run `npm run api-types` and commit it.");
    process.exit(1);
  }
} else {
  fs.writeFileSync(OUT, fresh);
}
