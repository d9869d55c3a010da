//! Native tests of the audit page's pure parts: the NDJSON stream cut into
//! lines whatever the chunking, events read into a run, plan correction,
//! the summary tables, the parameter form, error words and the bird's-eye
//! view's drawing.
//!
//! `fixtures/audit-planted.ndjson` is the event stream of a real run:
//! `cadet serve --models fixtures`, POST the 8 frames of
//! `fixtures/frames/planted/` to model `planted_head` with default
//! parameters, then `curl -H 'Accept: application/x-ndjson' …/events`.
//! They run natively (`cargo test`) and in Chromium (`wasm-pack test
//! --headless --chrome frontend`).
#![allow(clippy::unwrap_used, clippy::expect_used)] // a test that cannot set up should fail loudly

#[cfg(target_arch = "wasm32")]
use wasm_bindgen_test::wasm_bindgen_test as test;
#[cfg(target_arch = "wasm32")]
wasm_bindgen_test::wasm_bindgen_test_configure!(run_in_browser);

use cadet_api::{Event, EventLine, Phase, Progress, RunInfo, RunParams, RunStatus, parse_event};
use cadet_core::method::physics::PhysicsParams;
use cadet_report::audit_figures::frame_view;
use cadet_report::audit_tables::summary_tables;
use cadet_report::table::Cell;
use cadet_workbench::api::{ApiError, LineSplitter};
use cadet_workbench::components::nav::Page;
use cadet_workbench::state::audit::{
    AuditForm, PAGE_ROWS, RunView, list_key_target, progress_words, run_params, svg_title, unknown_query_keys, upload_words,
};

const STREAM: &str = include_str!("fixtures/audit-planted.ndjson");

/// The fixture's lines, read through the splitter in chunks of `size` bytes.
fn chunked(size: usize) -> Vec<String> {
    let mut splitter = LineSplitter::default();
    let mut lines: Vec<String> = STREAM.as_bytes().chunks(size).flat_map(|c| splitter.push(c)).collect();
    lines.extend(splitter.finish());
    lines
}

fn run_of(lines: &[String]) -> RunView {
    let mut run = RunView::new("f3e4eb7ad1b61c51");
    for line in lines {
        run.apply(parse_event(line).unwrap());
    }
    run
}

#[test]
fn lines_are_the_same_whatever_the_chunks() {
    let whole: Vec<String> = STREAM.lines().map(str::to_string).collect();
    assert_eq!(whole.len(), 27);
    for size in [1, 2, 3, 7, 64, 1000, 4096, STREAM.len()] {
        assert_eq!(chunked(size), whole, "chunks of {size} bytes");
    }
}

#[test]
fn a_character_split_across_chunks_is_decoded_whole() {
    let text = "{\"a\":\"ρ ≥ ρ_hi\"}\r\n\n{\"b\":1}";
    let bytes = text.as_bytes();
    for cut in 1..bytes.len() {
        let mut s = LineSplitter::default();
        let mut lines = s.push(&bytes[..cut]);
        lines.extend(s.push(&bytes[cut..]));
        lines.extend(s.finish());
        assert_eq!(lines, ["{\"a\":\"ρ ≥ ρ_hi\"}", "{\"b\":1}"], "cut at byte {cut}");
    }
}

#[test]
fn the_stream_builds_the_run() {
    let run = run_of(&chunked(333));
    assert_eq!(run.status, RunStatus::Done);
    assert!(run.ended);
    assert_eq!(run.last_id, 27);
    assert_eq!(run.ablation, Some((8, 8)));
    assert_eq!(run.masking, Some((8, 8)));
    assert_eq!(run.frames.len(), 8);
    assert!(run.errors.is_empty() && run.unreadable.is_empty());
    let first = &run.rows[0];
    assert_eq!((first.frame_id.as_str(), first.environment.as_str(), first.agents), ("planted-000", "sunny", 6));
    assert_eq!((first.pcr_flags, first.influence_flags, first.protected), (1, 2, 1));
    assert!((first.correction_m - 10.6264).abs() < 1e-3, "{}", first.correction_m);
    assert_eq!(run.rows.iter().map(|r| r.pcr_flags).sum::<usize>(), 6);
    assert_eq!(run.rows[1].correction_m, 0.0, "no flag, no correction");
    assert!((run.fraction() - 1.0).abs() < 1e-12);
    let summary = run.summary.as_ref().unwrap();
    assert_eq!((summary.frames, summary.agents), (8, 48));
}

#[test]
fn events_sent_again_after_a_reconnect_are_skipped() {
    let lines = chunked(4096);
    let mut run = run_of(&lines[..12]);
    let frames = run.frames.len();
    assert_eq!(run.last_id, 12);
    assert_eq!(run.status, RunStatus::Running);
    assert!(run.fraction() > 0.5 && run.fraction() < 1.0, "{}", run.fraction());
    // The server resumes after `last_id`; an overlap must not double a frame.
    for line in &lines[8..] {
        run.apply(parse_event(line).unwrap());
    }
    assert_eq!(frames, 1);
    assert_eq!(run.frames.len(), 8);
    assert_eq!(run, run_of(&lines));
}

#[test]
fn a_resumed_run_is_running_again_after_its_interrupted_notice() {
    let mut run = RunView::new("r");
    run.apply(parse_event(r#"{"type":"progress","id":1,"data":{"phase":"ablation","done":1,"total":3}}"#).unwrap());
    run.apply(parse_event(r#"{"type":"error","id":2,"data":{"code":"interrupted","message":"the server stopped","fatal":true}}"#).unwrap());
    assert_eq!(run.status, RunStatus::Interrupted);
    // Resumed: the server streams on after the stored notice.
    run.apply(parse_event(r#"{"type":"progress","id":3,"data":{"phase":"ablation","done":2,"total":3}}"#).unwrap());
    assert_eq!(run.status, RunStatus::Running);
    assert!(!run.ended);
}

#[test]
fn the_audit_page_names_the_query_keys_it_does_not_read() {
    assert_eq!(unknown_query_keys("?page=audit&run=abc"), None);
    let note = unknown_query_keys("?page=audit&foo=1&theta=9&foo=2").unwrap();
    assert!(note.starts_with("Ignored in the address: `foo`, `theta` (this page reads page= and run="), "{note}");
}

#[test]
fn notices_and_frame_errors() {
    let mut run = RunView::new("r");
    run.apply(parse_event(r#"{"type":"progress","id":1,"data":{"phase":"ablation","done":0,"total":3}}"#).unwrap());
    run.apply(parse_event(r#"{"type":"error","id":2,"data":{"code":"frame_failed","frame":1,"message":"bad","fatal":false}}"#).unwrap());
    assert!(!run.ended);
    assert_eq!(run.errors[0].frame, Some(1));
    let notice = parse_event(r#"{"type":"error","data":{"code":"interrupted","message":"the server stopped","fatal":true}}"#).unwrap();
    assert_eq!(notice.id, None);
    run.apply(notice);
    assert!(run.ended);
    assert_eq!(run.status, RunStatus::Interrupted);
    assert_eq!(run.last_id, 2, "a notice does not move resumption");
    assert_eq!(parse_event(r#"{"type":"keepalive","data":null}"#).unwrap().event, Event::Other(String::from("keepalive")));
    assert!(parse_event("{not json").unwrap_err().contains("unreadable event"));
    assert!(parse_event(r#"{"type":"progress","id":3,"data":{"phase":"ablation"}}"#).unwrap_err().contains("`progress`"));
    let Event::Progress(p) = parse_event(r#"{"type":"progress","id":4,"data":{"phase":"masking","done":2,"total":3}}"#).unwrap().event
    else {
        panic!("a progress event")
    };
    assert_eq!((p.phase, p.done, p.total), (Phase::Masking, 2, 3));
}

#[test]
fn summary_tables_carry_the_summary_numbers() {
    let run = run_of(&chunked(4096));
    let s = run.summary.as_ref().unwrap();
    let params = run_params(run.params.as_ref());
    let tables = summary_tables(s, &params);
    let names: Vec<&str> = tables.iter().map(|t| t.name.as_str()).collect();
    assert_eq!(names, ["influence", "stp3", "uniad", "collision", "internal", "cost"]);
    let cell = |name: &str, row: usize, col: usize| tables.iter().find(|t| t.name == name).unwrap().rows[row][col].clone();
    assert_eq!(cell("influence", 0, 0), Cell::text(format!("Causal agents (rho >= 0.6), n = {}", s.n_causal)));
    assert_eq!(cell("influence", 0, 1).value(), s.influence_causal);
    assert_eq!(cell("influence", 2, 1).shown(), "3.48");
    assert!(cell("influence", 2, 1).is_strong(), "the ratio is the headline");
    let ol = s.open_loop.unwrap();
    assert_eq!(cell("stp3", 0, 1).value(), Some(ol.base.stp3.l2_1s));
    assert_eq!(cell("stp3", 2, 7).value(), Some(s.flags_per_frame.pcr));
    assert_eq!(cell("stp3", 0, 6).value(), Some(s.csi_rho.base));
    assert_eq!(cell("uniad", 2, 4).value(), Some(ol.pcr_tcm.uniad.l2_avg));
    assert_eq!(cell("uniad", 1, 5).value(), ol.influence_tcm.uniad.col_avg.map(|c| 100.0 * c), "collision in %");
    assert_eq!(cell("collision", 5, 4).value(), ol.pcr_tcm.uniad.col_3s.map(|c| 100.0 * c), "PCR-TCM at t, 3 s");
    assert_eq!(cell("cost", 0, 1).value(), s.audit_ms_per_frame);
    for t in &tables {
        assert!(t.rows.iter().all(|r| r.len() == t.headers.len()), "{}: every row fills every column", t.name);
    }
    let mut no_gt = s.clone();
    no_gt.open_loop = None;
    no_gt.influence_ratio = None;
    let tables = summary_tables(&no_gt, &params);
    assert_eq!(tables[1].rows[0][1], Cell::Missing, "no logged trajectory, no L2");
    assert_eq!(tables[0].rows[2][1].shown(), "—");
}

#[test]
fn the_start_button_says_how_much_of_the_upload_is_sent() {
    assert_eq!(upload_words(None), "uploading…", "before the browser's first report");
    assert_eq!(upload_words(Some((0.0, 0.0))), "uploading…", "an empty body has no share");
    assert_eq!(upload_words(Some((1.0e6, 4.0e6))), "uploading… 25% of 4.0 MB");
    // Floored: never 100% while bytes are left; once every byte is out, the server is awaited.
    assert_eq!(upload_words(Some((999.0, 1000.0))), "uploading… 99% of 1.0 kB");
    assert_eq!(upload_words(Some((1000.0, 1000.0))), "uploaded 1.0 kB; waiting for the server…");
}

#[test]
fn the_form_checks_the_parameters_as_the_core_does() {
    let json: serde_json::Value = serde_json::from_str(&AuditForm::default().params_json().unwrap()).unwrap();
    assert_eq!(
        json,
        serde_json::json!({"theta": 0.5, "rho_lo": 0.2, "rho_hi": 0.6, "lambda": 1.0, "min_influence_m": 1.0, "min_score": 0.25, "removal": "mask", "stability": "class", "reach": "closing", "internal": true})
    );
    let bad = AuditForm { min_influence_m: -0.5, ..AuditForm::default() };
    assert!(bad.params_json().unwrap_err().contains("min_influence_m"));
    let paper = AuditForm { min_influence_m: 0.0, reach: cadet_core::method::physics::Reach::Fixed, ..AuditForm::default() };
    let back: cadet_api::RunParams = serde_json::from_str(&paper.params_json().unwrap()).unwrap();
    assert_eq!((back.params().min_influence_m(), back.reach()), (0.0, cadet_core::method::physics::Reach::Fixed));
    let bad = AuditForm { rho_lo: 0.7, ..AuditForm::default() };
    assert!(bad.params_json().unwrap_err().contains("rho_lo"));
    let bad = AuditForm { theta: 1.5, ..AuditForm::default() };
    assert!(bad.params_json().unwrap_err().contains("theta"));
    let bad = AuditForm { min_score: -0.1, ..AuditForm::default() };
    assert!(bad.params_json().unwrap_err().contains("min_score"));
    let bad = AuditForm { stability: cadet_core::method::stability::StabilityMode::Rerender, ..AuditForm::default() };
    assert!(bad.params_json().unwrap_err().contains("real frames offer none and class"));
}

#[test]
fn errors_are_read_from_the_body() {
    let body = r#"{"error":{"code":"invalid_frame","message":"frame file `x.safetensors`: truncated"}}"#;
    let e = ApiError::from_body(400, body, None);
    assert_eq!((e.code.as_str(), e.to_string().as_str()), ("invalid_frame", "frame file `x.safetensors`: truncated"));
    let busy = ApiError::from_body(503, r#"{"error":{"code":"busy","message":"the audit queue is full; retry later"}}"#, Some(10));
    assert_eq!(busy.to_string(), "the audit queue is full; retry later (the server asks to retry in 10 s)");
    let proxy = ApiError::from_body(502, "<html>Bad gateway</html>", None);
    assert_eq!(proxy.to_string(), "the server answered HTTP 502: <html>Bad gateway</html>");
    assert!(ApiError::from_body(401, "", None).unauthorized());
}

#[test]
fn figure_titles_come_from_the_svg() {
    let svg = r#"<svg><rect/><text x="1" font-weight="600">Agents flagged &amp; masked — frame planted-000</text><text>b</text></svg>"#;
    assert_eq!(svg_title(svg).as_deref(), Some("Agents flagged & masked — frame planted-000"));
    assert_eq!(svg_title("<svg/>"), None);
}

#[test]
fn the_birds_eye_view_draws_each_agent_in_view() {
    let run = run_of(&chunked(4096));
    let record = &run.frames[0];
    let drawing = frame_view(record, &run_params(run.params.as_ref()), &PhysicsParams::default(), Some(2));
    let count = |needle: &str| drawing.svg.matches(needle).count();
    assert_eq!(count(r#"class="agent""#) + drawing.hidden, record.agents.len());
    // The view grows from -10 m to take in the vehicle 12.6 m behind the ego:
    // every agent is drawn, at the scale of the least view.
    assert_eq!((drawing.hidden, drawing.px_per_m), (0, 8.0));
    assert_eq!(count(r#"class="mark-flag""#), 1);
    assert_eq!(count(r#"class="mark-protected""#), 1);
    assert_eq!(count(r#"class="mark-selected""#), 1);
    assert_eq!(count(r#"class="plan-base""#), 1);
    assert_eq!(count(r#"class="plan-tcm""#), 1);
    assert_eq!(count(r#"class="plan-gt""#), 1, "the planted frames carry a logged trajectory");
    assert!(drawing.svg.starts_with("<svg") && drawing.svg.trim_end().ends_with("</svg>"));
    // 80 m along x (drawn up the page), at most 50 m across.
    assert!(drawing.height > drawing.width);
}

#[test]
fn the_page_comes_from_the_query() {
    assert_eq!(Page::from_query("?page=audit"), Page::Audit);
    assert_eq!(Page::from_query("?run=abc&page=audit"), Page::Audit);
    assert_eq!(Page::from_query("?theta=0.3"), Page::Workbench);
    assert_eq!(Page::from_query(""), Page::Workbench);
}

#[test]
fn a_run_learns_what_it_is_without_its_status_moving() {
    let lines = chunked(4096);
    let mut run = run_of(&lines[..12]);
    assert!(run.model.is_empty(), "a just-started run knows only its id");
    let info: RunInfo = serde_json::from_str(
        r#"{"id":"r","status":"done","model":"planted_head","params":{"theta":0.45,"rho_lo":0.2,"rho_hi":0.6,"lambda":1.0,"removal":"mask","internal":true},"frames":8,"created_ms":1,"updated_ms":2,"events":30}"#,
    )
    .unwrap();
    run.learn(&info);
    assert_eq!((run.model.as_str(), run.files), ("planted_head", Some(8)));
    assert_eq!(run.status, RunStatus::Running, "the stream, not the description, says where a watched run is");
    run.describe(&info);
    assert_eq!(run.status, RunStatus::Done);
}

#[test]
fn the_frame_table_keys_walk_the_rows_and_stop_at_the_ends() {
    assert_eq!(list_key_target("ArrowDown", 0, 8), Some(1));
    assert_eq!(list_key_target("ArrowDown", 7, 8), Some(7), "the last row stays");
    assert_eq!(list_key_target("ArrowUp", 0, 8), Some(0), "the first row stays");
    assert_eq!(list_key_target("ArrowUp", 5, 8), Some(4));
    assert_eq!(list_key_target("PageDown", 0, 40), Some(PAGE_ROWS));
    assert_eq!(list_key_target("PageDown", 35, 40), Some(39));
    assert_eq!(list_key_target("PageUp", 3, 40), Some(0));
    assert_eq!(list_key_target("Home", 6, 8), Some(0));
    assert_eq!(list_key_target("End", 2, 8), Some(7));
    // A row beyond the list (the run was replaced) counts as its last.
    assert_eq!(list_key_target("ArrowUp", 20, 8), Some(6));
    // Other keys keep their meaning; an empty list has no row to go to.
    assert_eq!(list_key_target("Tab", 2, 8), None);
    assert_eq!(list_key_target("Enter", 2, 8), None);
    assert_eq!(list_key_target("ArrowDown", 0, 0), None);
}

#[test]
fn a_screen_reader_hears_the_phases_change_not_every_frame() {
    let running = RunStatus::Running;
    assert_eq!(progress_words(RunStatus::Queued, None, None, None), "");
    // Every frame of the ablation phase says the same words: nothing new to announce.
    let during: Vec<String> = (0..8).map(|k| progress_words(running, Some((k, 8)), None, None)).collect();
    assert!(during.iter().all(|w| w == "Ablation running."), "{during:?}");
    assert_eq!(progress_words(running, Some((8, 8)), None, Some((3, 8))), "Ablation done; masking running.");
    assert_eq!(progress_words(running, Some((8, 8)), None, Some((8, 8))), "Masking done.");
    assert_eq!(progress_words(RunStatus::Done, Some((8, 8)), None, Some((8, 8))), "Run done.");
    assert_eq!(progress_words(RunStatus::Interrupted, Some((3, 8)), None, None), "Run interrupted.");
    // Prototype removal's dictionary pass, from its start to the masking phase.
    for done in [0, 5, 8] {
        assert_eq!(progress_words(running, Some((8, 8)), Some((done, 8)), None), "Ablation done; dictionary running.");
    }
    assert_eq!(progress_words(running, Some((8, 8)), Some((8, 8)), Some((0, 8))), "Ablation done; masking running.");
}

#[test]
fn a_refusal_marks_every_field_it_is_about() {
    let form = |f: fn(&mut AuditForm)| {
        let mut form = AuditForm::default();
        f(&mut form);
        form.invalid_fields()
    };
    assert!(AuditForm::default().invalid_fields().is_empty());
    assert_eq!(form(|f| f.theta = 7.0), ["theta"]);
    // The gate's order is about both; a rho out of [0, 1] only about itself.
    assert_eq!(form(|f| (f.rho_lo, f.rho_hi) = (0.7, 0.6)), ["rho_lo", "rho_hi"]);
    assert_eq!(form(|f| f.rho_lo = 1.5), ["rho_lo"]);
    assert_eq!(form(|f| f.rho_hi = -0.1), ["rho_hi"]);
    assert_eq!(form(|f| f.min_score = -1.0), ["min_score"]);
    assert_eq!(form(|f| f.min_influence_m = f64::NAN), ["min_influence_m"]);
    // Several at once are all marked (the constructors stop at the first).
    assert_eq!(form(|f| (f.theta, f.lambda, f.min_score) = (2.0, -1.0, 3.0)), ["theta", "lambda", "min_score"]);
    let theta = AuditForm { theta: 7.0, ..AuditForm::default() };
    assert!(theta.params_json().unwrap_err().contains("theta"));
}

#[test]
fn a_prototype_run_counts_its_dictionary_pass_and_its_fraction_never_steps_back() {
    let mut run = RunView::new("r1");
    run.params = Some(RunParams::from_request(Some(r#"{"removal": "prototype"}"#)).unwrap());
    assert!(run.has_dictionary(), "known from the parameters before the phase starts");
    let mut seen = vec![run.fraction()];
    let mut id = 0;
    for (phase, done) in
        [(Phase::Ablation, 0), (Phase::Ablation, 6), (Phase::Dictionary, 0), (Phase::Dictionary, 3), (Phase::Dictionary, 6)]
            .into_iter()
            .chain([(Phase::Masking, 0), (Phase::Masking, 6)])
    {
        id += 1;
        run.apply(EventLine { id: Some(id), event: Event::Progress(Progress { phase, done, total: 6 }) });
        seen.push(run.fraction());
    }
    assert!(seen.windows(2).all(|w| w[0] <= w[1]), "{seen:?}");
    assert!((seen[4] - 0.5).abs() < 1e-12, "ablation done, dictionary half: {}", seen[4]);
    assert_eq!(run.dictionary, Some((6, 6)));
    // A mask run has no dictionary phase: two phases, each half.
    let mut masked = RunView::new("r2");
    masked.apply(EventLine { id: Some(1), event: Event::Progress(Progress { phase: Phase::Ablation, done: 6, total: 6 }) });
    assert!(!masked.has_dictionary() && (masked.fraction() - 0.5).abs() < 1e-12);
}
