//! The opset a model file declares, read from its protobuf without loading
//! the graph: ONNX Runtime does not report it, and DESIGN.md section 3
//! fixes "opset >= 17" as part of the head contract.
//!
//! An ONNX file is a `ModelProto`; its `opset_import` (field 8) is a
//! repeated `OperatorSetIdProto { domain = 1: string, version = 2: int64 }`.
//! Only the top-level fields are walked, and the graph (field 7, which holds
//! the weights) is skipped by seeking, so a 100 MB head costs a few reads.

use std::io::{self, BufRead, Read, Seek, SeekFrom};

/// The lowest opset of the default ONNX domain the contract accepts.
pub const MIN_OPSET: i64 = 17;

const OPSET_IMPORT_FIELD: u64 = 8;
/// An `OperatorSetIdProto` is a domain name and a number; anything larger
/// than this is not one, and is refused before it is allocated.
const MAX_OPSET_ENTRY_BYTES: u64 = 4096;

/// The version of the default domain (`""` or `"ai.onnx"`) that the model
/// imports, or `None` when it imports none.
pub fn default_domain_opset(reader: &mut (impl BufRead + Seek)) -> io::Result<Option<i64>> {
    let mut found = None;
    while !reader.fill_buf()?.is_empty() {
        let key = varint(reader)?;
        let (field, wire) = (key >> 3, key & 7);
        match wire {
            0 => {
                varint(reader)?;
            }
            1 => skip(reader, 8)?,
            2 => {
                let len = varint(reader)?;
                if field == OPSET_IMPORT_FIELD {
                    if len > MAX_OPSET_ENTRY_BYTES {
                        return Err(invalid(format!("an opset_import entry of {len} bytes")));
                    }
                    let mut entry = vec![0; len as usize];
                    reader.read_exact(&mut entry)?;
                    let (domain, version) = opset_entry(&entry)?;
                    if domain.is_empty() || domain == "ai.onnx" {
                        found = Some(version);
                    }
                } else {
                    skip(reader, len)?;
                }
            }
            5 => skip(reader, 4)?,
            other => return Err(invalid(format!("wire type {other} at the top level"))),
        }
    }
    Ok(found)
}

fn opset_entry(mut bytes: &[u8]) -> io::Result<(String, i64)> {
    let (mut domain, mut version) = (String::new(), 0_i64);
    while !bytes.is_empty() {
        let key = varint(&mut bytes)?;
        match (key >> 3, key & 7) {
            (1, 2) => {
                let len = varint(&mut bytes)? as usize;
                let text = bytes.get(..len).ok_or_else(|| invalid("a truncated opset domain".into()))?;
                domain = String::from_utf8_lossy(text).into_owned();
                bytes = &bytes[len..];
            }
            // int64 on the wire: a negative version is ten bytes of two's
            // complement, which the cast reads back as negative.
            #[allow(clippy::cast_possible_wrap, reason = "protobuf int64 is the u64 varint reinterpreted")]
            (2, 0) => version = varint(&mut bytes)? as i64,
            (_, 0) => {
                varint(&mut bytes)?;
            }
            (_, 2) => {
                let len = varint(&mut bytes)? as usize;
                bytes = bytes.get(len..).ok_or_else(|| invalid("a truncated opset_import entry".into()))?;
            }
            (_, wire) => return Err(invalid(format!("wire type {wire} in an opset_import entry"))),
        }
    }
    Ok((domain, version))
}

fn varint(reader: &mut impl Read) -> io::Result<u64> {
    let mut value = 0_u64;
    for shift in (0..64).step_by(7) {
        let mut byte = [0_u8];
        reader.read_exact(&mut byte)?;
        value |= u64::from(byte[0] & 0x7f) << shift;
        if byte[0] & 0x80 == 0 {
            return Ok(value);
        }
    }
    Err(invalid("a varint longer than ten bytes".into()))
}

fn skip(reader: &mut (impl BufRead + Seek), len: u64) -> io::Result<()> {
    let len = i64::try_from(len).map_err(|_| invalid(format!("a field of {len} bytes")))?;
    reader.seek(SeekFrom::Current(len))?;
    // Seeking past the end succeeds; the file is then shorter than it says.
    if reader.fill_buf()?.is_empty() && reader.stream_position()? > reader.seek(SeekFrom::End(0))? {
        return Err(invalid("a field that runs past the end of the file".into()));
    }
    Ok(())
}

#[allow(clippy::needless_pass_by_value, reason = "every caller builds the text for this call")]
fn invalid(what: String) -> io::Error {
    io::Error::new(io::ErrorKind::InvalidData, format!("not an ONNX model: {what}"))
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Cursor;

    fn entry(domain: &str, version: u8) -> Vec<u8> {
        let mut e = vec![0x0a, domain.len() as u8];
        e.extend_from_slice(domain.as_bytes());
        e.extend_from_slice(&[0x10, version]);
        let mut field = vec![(8 << 3) | 2, e.len() as u8];
        field.extend(e);
        field
    }

    fn opset(bytes: Vec<u8>) -> io::Result<Option<i64>> {
        default_domain_opset(&mut Cursor::new(bytes))
    }

    #[test]
    fn the_default_domain_is_read_past_the_graph_and_other_domains() {
        // ir_version = 8, a 3-byte graph (field 7), com.microsoft 1, "" 13, producer "x".
        let mut model = vec![0x08, 8, (7 << 3) | 2, 3, 1, 2, 3];
        model.extend(entry("com.microsoft", 1));
        model.extend(entry("", 13));
        model.extend([(2 << 3) | 2, 1, b'x']);
        assert_eq!(opset(model).unwrap(), Some(13));
        assert_eq!(opset(entry("ai.onnx", 17)).unwrap(), Some(17));
        assert_eq!(opset(entry("com.microsoft", 1)).unwrap(), None);
        assert_eq!(opset(Vec::new()).unwrap(), None);
    }

    #[test]
    fn a_file_that_is_not_a_model_is_an_error_not_a_guess() {
        // A graph that claims 100 bytes of a 3-byte file.
        let err = opset(vec![(7 << 3) | 2, 100, 1, 2, 3]).unwrap_err();
        assert!(err.to_string().contains("runs past the end"), "{err}");
        assert!(opset(vec![(1 << 3) | 3]).unwrap_err().to_string().contains("wire type 3"));
        assert!(opset(vec![0x08, 0x80]).is_err(), "a truncated varint");
        let huge = vec![(8 << 3) | 2, 0xff, 0xff, 0x03];
        assert!(opset(huge).unwrap_err().to_string().contains("opset_import entry of"));
    }
}
