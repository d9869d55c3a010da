// Starts the bench worker (frontend/src/bin/bench_worker.rs). Trunk's own
// loader shim calls wasm-bindgen's init with a bare URL, a form wasm-bindgen
// 0.2.129 deprecates with a console warning in every worker; this passes the
// object it asks for.
importScripts("./bench-worker.js");
wasm_bindgen({ module_or_path: "./bench-worker_bg.wasm" });
