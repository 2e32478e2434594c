// Checks what the browser tests need before they run: the ground station
// binary built by cargo, and Debian's Chromium. Fails with what to do.

import fs from "node:fs";
import { CHROMIUM, GCS } from "./harness.mjs";

const missing = [];
if (!fs.existsSync(GCS)) missing.push(`${GCS} is missing: build it first with \`cargo build -p rowpilot-gcs\` (in the repository root).`);
if (!fs.existsSync(CHROMIUM)) missing.push(`${CHROMIUM} is missing: install Debian's chromium (\`apt-get install -y chromium\`) or set CHROMIUM=/path/to/chromium.`);
if (missing.length) {
  console.error("web tests cannot run:\n  " + missing.join("\n  "));
  process.exit(1);
}
