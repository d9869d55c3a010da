//! Writing frame files: the one writer (`cadet frames synth`, the Python
//! package's `cadet.write_frame`). A frame is encoded, then read back with
//! the reader's every check before a byte reaches the disk, so a file this
//! writes is one `cadet audit` accepts; the file appears by rename, so a
//! failed write never replaces what was there.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use safetensors::Dtype;
use safetensors::tensor::TensorView;

use super::{Frame, FrameError, FrameLimits, Problem, Tensor, Values, parse_frame};

/// The bytes of a frame file: the tensors, and the metadata with its keys in
/// sorted order (the same frame gives the same bytes on every run).
pub fn encode_frame(tensors: &BTreeMap<String, Tensor>, metadata: &BTreeMap<String, String>) -> Result<Vec<u8>, Problem> {
    let raw: Vec<(&str, Dtype, &[usize], Vec<u8>)> =
        tensors.iter().map(|(name, t)| (name.as_str(), dtype(&t.values), t.shape.as_slice(), bytes(&t.values))).collect();
    let views = raw
        .iter()
        .map(|(name, dtype, shape, data)| {
            TensorView::new(*dtype, shape.to_vec(), data)
                .map(|view| (*name, view))
                .map_err(|e| Problem::Malformed(format!("tensor `{name}`: {e} (shape {shape:?}, {} bytes)", data.len())))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let metadata: HashMap<String, String> = metadata.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
    let file = safetensors::serialize(views, Some(metadata)).map_err(|e| Problem::Malformed(e.to_string()))?;
    with_sorted_metadata(&file).map_err(Problem::Malformed)
}

/// A frame built in memory from named tensors, checked as the reader checks
/// a file (`name` stands for the path in errors): what a closed loop audits
/// every tick without a file.
pub fn frame_in_memory(
    name: &Path,
    tensors: &BTreeMap<String, Tensor>,
    metadata: &BTreeMap<String, String>,
    limits: &FrameLimits,
) -> Result<Frame, FrameError> {
    checked_bytes(name, tensors, metadata, limits).map(|(_, frame)| frame)
}

/// The encoded frame and the frame the reader makes of it (`path` names it
/// in errors).
fn checked_bytes(
    path: &Path,
    tensors: &BTreeMap<String, Tensor>,
    metadata: &BTreeMap<String, String>,
    limits: &FrameLimits,
) -> Result<(Vec<u8>, Frame), FrameError> {
    let fail = |problems: Vec<Problem>| FrameError { path: path.to_path_buf(), problems };
    let bytes = encode_frame(tensors, metadata).map_err(|p| fail(vec![p]))?;
    // The reader's limit on the file, before its other checks (a file over
    // it is refused unread: written, it could never be audited).
    if bytes.len() as u64 > limits.max_file_bytes {
        return Err(fail(vec![Problem::TooLarge { bytes: bytes.len() as u64, limit: limits.max_file_bytes }]));
    }
    let frame = parse_frame(&bytes, path, limits).map_err(fail)?;
    Ok((bytes, frame))
}

/// Encodes a frame, checks it as the reader would, and writes it to `path`
/// whole or not at all ([`crate::atomic`]). Returns the frame as read back.
pub fn write_frame(
    path: &Path,
    tensors: &BTreeMap<String, Tensor>,
    metadata: &BTreeMap<String, String>,
    limits: &FrameLimits,
) -> Result<Frame, FrameError> {
    let (bytes, frame) = checked_bytes(path, tensors, metadata, limits)?;
    crate::atomic::write(path, &bytes)
        .map_err(|e| FrameError { path: path.to_path_buf(), problems: vec![Problem::Unwritable(e.to_string())] })?;
    Ok(frame)
}

fn dtype(values: &Values) -> Dtype {
    match values {
        Values::F32(_) => Dtype::F32,
        Values::I64(_) => Dtype::I64,
        Values::U8(_) => Dtype::U8,
        Values::Bool(_) => Dtype::BOOL,
    }
}

fn bytes(values: &Values) -> Vec<u8> {
    match values {
        Values::F32(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        Values::I64(v) => v.iter().flat_map(|x| x.to_le_bytes()).collect(),
        Values::U8(v) => v.clone(),
        Values::Bool(v) => v.iter().map(|&b| u8::from(b)).collect(),
    }
}

/// The same file with the header's `__metadata__` keys in sorted order.
///
/// safetensors takes the metadata as a `HashMap` and writes it in that map's
/// order, which is seeded per process: the same frame gave different bytes
/// on every run. Tensor offsets count from the end of the header, so only
/// the header is rewritten (padded to 8 bytes, as safetensors pads it).
fn with_sorted_metadata(file: &[u8]) -> Result<Vec<u8>, String> {
    let header_len = file.get(..8).and_then(|b| <[u8; 8]>::try_from(b).ok()).map(u64::from_le_bytes).ok_or("no header length")?;
    let header_end = usize::try_from(header_len).ok().and_then(|n| n.checked_add(8)).filter(|&end| end <= file.len()).ok_or("no header")?;
    let mut header: serde_json::Map<String, serde_json::Value> =
        serde_json::from_slice(&file[8..header_end]).map_err(|e| format!("the header: {e}"))?;
    if let Some(serde_json::Value::Object(metadata)) = header.get_mut("__metadata__") {
        metadata.sort_keys();
    }
    let mut text = serde_json::to_vec(&header).map_err(|e| e.to_string())?;
    text.resize(text.len().next_multiple_of(8), b' ');
    let mut out = Vec::with_capacity(8 + text.len() + file.len() - header_end);
    out.extend_from_slice(&(text.len() as u64).to_le_bytes());
    out.extend_from_slice(&text);
    out.extend_from_slice(&file[header_end..]);
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f32s(shape: &[usize], v: Vec<f32>) -> Tensor {
        Tensor { shape: shape.to_vec(), values: Values::F32(v) }
    }

    fn minimal() -> (BTreeMap<String, Tensor>, BTreeMap<String, String>) {
        let tensors = [
            ("agent_boxes", f32s(&[1, 7], vec![10.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0])),
            ("agent_velocity", f32s(&[1, 2], vec![3.0, 0.0])),
            ("agent_class", Tensor { shape: vec![1], values: Values::I64(vec![0]) }),
            ("agent_score", f32s(&[1], vec![0.9])),
            ("ego_velocity", f32s(&[2], vec![8.0, 0.0])),
        ];
        let metadata = [("class_names", r#"["car"]"#), ("environment", "night"), ("frame_id", "f0")];
        (
            tensors.into_iter().map(|(k, t)| (k.to_string(), t)).collect(),
            metadata.into_iter().map(|(k, v)| (k.to_string(), v.to_string())).collect(),
        )
    }

    #[test]
    fn a_written_frame_reads_back_and_the_same_frame_gives_the_same_bytes() {
        let dir = std::env::temp_dir().join(format!("cadet-write-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("f0.safetensors");
        let (tensors, metadata) = minimal();
        let frame = write_frame(&path, &tensors, &metadata, &FrameLimits::default()).unwrap();
        assert_eq!((frame.frame_id.as_str(), frame.environment.as_str(), frame.agents.len()), ("f0", "night", 1));
        let again = super::super::read_frame(&path, &FrameLimits::default()).unwrap();
        assert_eq!(again.inputs, frame.inputs);
        assert_eq!(encode_frame(&tensors, &metadata).unwrap(), std::fs::read(&path).unwrap());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_bad_frame_is_refused_with_every_problem_and_nothing_is_written() {
        let dir = std::env::temp_dir().join(format!("cadet-write-bad-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("bad.safetensors");
        std::fs::write(&path, b"what was there").unwrap();
        let (mut tensors, metadata) = minimal();
        tensors.insert("agent_score".into(), f32s(&[1], vec![f32::NAN]));
        tensors.remove("ego_velocity");
        let err = write_frame(&path, &tensors, &metadata, &FrameLimits::default()).unwrap_err().to_string();
        assert!(err.contains("agent_score") && err.contains("ego_velocity"), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), b"what was there", "nothing already stored is lost");
        // A shape that does not fit the data is named too.
        let (mut tensors, metadata) = minimal();
        tensors.insert("agent_boxes".into(), f32s(&[2, 7], vec![0.0; 7]));
        let err = write_frame(&path, &tensors, &metadata, &FrameLimits::default()).unwrap_err().to_string();
        assert!(err.contains("agent_boxes"), "{err}");
        // A frame over the reader's size limit is not written: no audit could read it.
        let (tensors, metadata) = minimal();
        let size = encode_frame(&tensors, &metadata).unwrap().len() as u64;
        let small = FrameLimits { max_file_bytes: size - 1, ..FrameLimits::default() };
        let err = write_frame(&path, &tensors, &metadata, &small).unwrap_err().to_string();
        assert!(err.contains(&format!("file is {size} bytes, over the {}-byte limit", size - 1)), "{err}");
        assert_eq!(std::fs::read(&path).unwrap(), b"what was there", "nothing already stored is lost");
        assert!(write_frame(&path, &tensors, &metadata, &FrameLimits { max_file_bytes: size, ..small }).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }
    #[test]
    fn boxes_without_size_and_ambiguous_class_names_are_refused() {
        let limits = FrameLimits::default();
        for (dims, bad) in [([4.5, 1.9, 1.6], false), ([4.5, 0.0, 1.6], true), ([-1.0, 1.9, 1.6], true), ([4.5, 1.9, 0.0], true)] {
            let (mut tensors, metadata) = minimal();
            let mut boxes = vec![10.0, 0.0, 0.8, dims[0], dims[1], dims[2], 0.0];
            boxes.extend([20.0, 3.0, 0.8, 4.5, 1.9, 1.6, 0.0]);
            tensors.insert("agent_boxes".into(), f32s(&[2, 7], boxes));
            tensors.insert("agent_velocity".into(), f32s(&[2, 2], vec![0.0; 4]));
            tensors.insert("agent_class".into(), Tensor { shape: vec![2], values: Values::I64(vec![0, 0]) });
            tensors.insert("agent_score".into(), f32s(&[2], vec![0.9, 0.8]));
            match frame_in_memory(Path::new("t"), &tensors, &metadata, &limits) {
                Ok(_) => assert!(!bad, "{dims:?} accepted"),
                Err(e) => {
                    let e = e.to_string();
                    assert!(bad, "{dims:?} refused: {e}");
                    assert!(e.contains("agent 0 has a box of") && e.contains("each must be > 0") && !e.contains("agent 1"), "{e}");
                }
            }
        }
        for (names, problem) in
            [(r#"["car", ""]"#, "entry 1 is an empty name"), (r#"["car", "tree", "car"]"#, r#"entry 2 repeats the name "car""#)]
        {
            let (tensors, mut metadata) = minimal();
            metadata.insert("class_names".into(), names.into());
            let e = frame_in_memory(Path::new("t"), &tensors, &metadata, &limits).unwrap_err().to_string();
            assert!(e.contains(problem), "{names}: {e}");
        }
    }

    #[test]
    fn ground_truth_without_what_it_belongs_to_and_masks_beyond_0_1_are_refused() {
        let limits = FrameLimits::default();
        let mask = |shape: &[usize], v: Vec<u8>| Tensor { shape: shape.to_vec(), values: Values::U8(v) };
        let cases: [(Vec<(&str, Tensor)>, &str); 4] = [
            (vec![("gt_plan_mask", mask(&[2], vec![1, 1]))], "tensor `gt_plan_mask` is present without `gt_plan`"),
            (vec![("gt_future_boxes", f32s(&[2, 1, 7], vec![1.0; 14]))], "tensor `gt_future_boxes` is present without `gt_plan`"),
            (
                vec![("gt_plan", f32s(&[2, 2], vec![1.0; 4])), ("gt_future_mask", mask(&[2, 1], vec![1, 1]))],
                "tensor `gt_future_mask` is present without `gt_future_boxes`",
            ),
            (
                vec![("gt_plan", f32s(&[2, 2], vec![1.0; 4])), ("gt_plan_mask", mask(&[2], vec![1, 2]))],
                "tensor `gt_plan_mask` has value 2 at element 1; a mask holds 0 or 1",
            ),
        ];
        for (extra, problem) in cases {
            let (mut tensors, metadata) = minimal();
            tensors.extend(extra.into_iter().map(|(k, t)| (k.to_string(), t)));
            let e = frame_in_memory(Path::new("t"), &tensors, &metadata, &limits).unwrap_err().to_string();
            assert!(e.contains(problem), "{problem}: {e}");
        }
        let (mut tensors, metadata) = minimal();
        tensors.insert("gt_plan".into(), f32s(&[2, 2], vec![1.0; 4]));
        tensors.insert("gt_plan_mask".into(), mask(&[2], vec![1, 0]));
        assert!(frame_in_memory(Path::new("t"), &tensors, &metadata, &limits).is_ok());
    }

    #[test]
    fn a_per_agent_input_must_have_one_row_per_agent() {
        let limits = FrameLimits::default();
        let (mut tensors, metadata) = minimal();
        tensors.insert("agent_features".into(), f32s(&[2, 4], vec![0.0; 8]));
        let e = frame_in_memory(Path::new("t"), &tensors, &metadata, &limits).unwrap_err().to_string();
        assert!(e.contains("tensor `agent_features` has shape [2, 4], expected [1, ...] (a per-agent input)"), "{e}");
        tensors.insert("agent_features".into(), f32s(&[1, 4], vec![0.0; 4]));
        tensors.insert("ego_features".into(), f32s(&[2, 4], vec![0.0; 8])); // not per-agent: any shape
        assert!(frame_in_memory(Path::new("t"), &tensors, &metadata, &limits).is_ok());
    }
}
