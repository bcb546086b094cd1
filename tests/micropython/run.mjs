import { loadMicroPython } from "@micropython/micropython-webassembly-pyscript";
import { readFileSync } from "node:fs";
import { basename } from "node:path";
const [script, ...modules] = process.argv.slice(2);
let out = "";
const mp = await loadMicroPython({ stdout: (s) => { out += s + "\n"; }, stderr: (s) => process.stderr.write(s + "\n") });
for (const m of modules) mp.FS.writeFile("/" + basename(m), readFileSync(m, "utf8"));
try { mp.runPython(readFileSync(script, "utf8")); } catch (e) { process.stderr.write(String(e) + "\n"); process.exit(1); }
process.stdout.write(out);
