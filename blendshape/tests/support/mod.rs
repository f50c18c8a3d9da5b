//! Shared by the fuzz and glTF tests (here and in `cli/tests/fuzz.rs`): structured mutations of
//! valid files, and the GLB container.
#![allow(dead_code)]

use proptest::prelude::*;

/// One edit of a valid file.
#[derive(Debug, Clone)]
pub enum Mutation {
    Flip(usize, u8),
    Cut(usize, usize),
    Repeat(usize, usize),
    Insert(usize, &'static str),
}

/// Edits of a file: bytes flipped, ranges cut or repeated, and `tokens` inserted.
pub fn mutation(tokens: Vec<&'static str>) -> impl Strategy<Value = Mutation> {
    let token = prop::sample::select(tokens);
    prop_oneof![
        (any::<usize>(), any::<u8>()).prop_map(|(a, b)| Mutation::Flip(a, b)),
        (any::<usize>(), 0usize..24).prop_map(|(a, n)| Mutation::Cut(a, n)),
        (any::<usize>(), 0usize..32).prop_map(|(a, n)| Mutation::Repeat(a, n)),
        (any::<usize>(), token).prop_map(|(a, t)| Mutation::Insert(a, t)),
    ]
}

/// `valid` with `edits` applied in order.
pub fn mutate_bytes(valid: &[u8], edits: &[Mutation]) -> Vec<u8> {
    let mut bytes = valid.to_vec();
    for edit in edits {
        let at = |a: usize, len: usize| if len == 0 { 0 } else { a % (len + 1) };
        match *edit {
            Mutation::Flip(a, b) if !bytes.is_empty() => {
                let i = a % bytes.len();
                bytes[i] ^= b | 1;
            }
            Mutation::Flip(..) => {}
            Mutation::Cut(a, n) => {
                let i = at(a, bytes.len());
                let end = (i + n).min(bytes.len());
                bytes.drain(i..end);
            }
            Mutation::Repeat(a, n) => {
                let i = at(a, bytes.len());
                let end = (i + n).min(bytes.len());
                let piece = bytes[i..end].to_vec();
                bytes.splice(i..i, piece);
            }
            Mutation::Insert(a, t) => {
                let i = at(a, bytes.len());
                bytes.splice(i..i, t.bytes());
            }
        }
    }
    bytes
}

/// A GLB container around `json` and `bin`, laid out as the spec says (chunks padded to 4).
pub fn glb(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let mut text = json.to_vec();
    while text.len() % 4 != 0 {
        text.push(b' ');
    }
    let mut bin = bin.to_vec();
    while bin.len() % 4 != 0 {
        bin.push(0);
    }
    let mut out = b"glTF".to_vec();
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&((28 + text.len() + bin.len()) as u32).to_le_bytes());
    out.extend_from_slice(&(text.len() as u32).to_le_bytes());
    out.extend_from_slice(b"JSON");
    out.extend_from_slice(&text);
    out.extend_from_slice(&(bin.len() as u32).to_le_bytes());
    out.extend_from_slice(b"BIN\0");
    out.extend_from_slice(&bin);
    out
}
