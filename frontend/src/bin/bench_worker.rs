//! The bench worker: `run_seed` + `aggregate` off the page's main thread.
fn main() {
    console_error_panic_hook::set_once();
    #[cfg(target_arch = "wasm32")]
    cadet_workbench::worker::start();
}
