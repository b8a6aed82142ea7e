//! LZF (liblzf) compression, as used by PCD's `binary_compressed` data.
//!
//! Format: a control byte `c`; `c < 32` starts a literal run of `c + 1` bytes; otherwise
//! `len = c >> 5` (7 means "add the next byte"), the back-reference offset is
//! `((c & 31) << 8) + next byte + 1`, and `len + 2` bytes are copied from that far back.

/// Decompress `input` into exactly `expected_len` bytes.
pub fn decompress(input: &[u8], expected_len: usize) -> Result<Vec<u8>, String> {
    let mut out: Vec<u8> = Vec::with_capacity(expected_len);
    let mut i = 0;
    while i < input.len() {
        let ctrl = input[i] as usize;
        i += 1;
        if ctrl < 32 {
            let n = ctrl + 1;
            if i + n > input.len() {
                return Err(format!(
                    "literal run of {n} bytes at byte {} runs past the end",
                    i - 1
                ));
            }
            if out.len() + n > expected_len {
                return Err(format!(
                    "data decompresses to more than the declared {expected_len} bytes"
                ));
            }
            out.extend_from_slice(&input[i..i + n]);
            i += n;
        } else {
            let mut len = ctrl >> 5;
            if len == 7 {
                let Some(&b) = input.get(i) else {
                    return Err("back-reference length byte missing at the end".into());
                };
                len += b as usize;
                i += 1;
            }
            let Some(&b) = input.get(i) else {
                return Err("back-reference offset byte missing at the end".into());
            };
            i += 1;
            let offset = ((ctrl & 31) << 8) + b as usize + 1;
            let len = len + 2;
            if offset > out.len() {
                return Err(format!(
                    "back-reference {offset} bytes back, only {} decoded",
                    out.len()
                ));
            }
            if out.len() + len > expected_len {
                return Err(format!(
                    "data decompresses to more than the declared {expected_len} bytes"
                ));
            }
            let start = out.len() - offset;
            for k in 0..len {
                let v = out[start + k];
                out.push(v);
            }
        }
    }
    if out.len() != expected_len {
        return Err(format!(
            "data decompresses to {} bytes, header declares {expected_len}",
            out.len()
        ));
    }
    Ok(out)
}

/// Compress `input` (greedy matching with a 3-byte hash table; any LZF decoder reads it).
pub fn compress(input: &[u8]) -> Vec<u8> {
    const HLOG: usize = 14;
    const MAX_OFF: usize = 1 << 13;
    const MAX_REF: usize = (1 << 8) + (1 << 3); // 264
    let mut table = vec![usize::MAX; 1 << HLOG];
    let mut out = Vec::with_capacity(input.len() / 2 + 16);
    let mut lit_start = 0usize;
    let flush_literals = |out: &mut Vec<u8>, from: usize, to: usize| {
        let mut s = from;
        while s < to {
            let n = (to - s).min(32);
            out.push((n - 1) as u8);
            out.extend_from_slice(&input[s..s + n]);
            s += n;
        }
    };
    let mut i = 0usize;
    while i + 2 < input.len() {
        let h = ((input[i] as usize) << 16 | (input[i + 1] as usize) << 8 | input[i + 2] as usize)
            .wrapping_mul(2654435761)
            >> 8
            & ((1 << HLOG) - 1);
        let cand = table[h];
        table[h] = i;
        if cand != usize::MAX
            && i - cand <= MAX_OFF
            && input[cand] == input[i]
            && input[cand + 1] == input[i + 1]
            && input[cand + 2] == input[i + 2]
        {
            let max_len = (input.len() - i).min(MAX_REF);
            let mut len = 3;
            while len < max_len && input[cand + len] == input[i + len] {
                len += 1;
            }
            flush_literals(&mut out, lit_start, i);
            let off = i - cand - 1;
            let l = len - 2;
            if l < 7 {
                out.push(((l << 5) | (off >> 8)) as u8);
            } else {
                out.push(((7 << 5) | (off >> 8)) as u8);
                out.push((l - 7) as u8);
            }
            out.push((off & 0xff) as u8);
            i += len;
            lit_start = i;
        } else {
            i += 1;
        }
    }
    flush_literals(&mut out, lit_start, input.len());
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_known_stream() {
        let data: Vec<u8> = (0..20_000u32)
            .flat_map(|i| ((i / 7) as f32).to_le_bytes())
            .collect();
        let c = compress(&data);
        assert!(c.len() < data.len() / 2);
        assert_eq!(decompress(&c, data.len()).unwrap(), data);
        // Hand-made stream: literal "abc", then a back-reference of 6 bytes, 3 back: "abcabcabc".
        let stream = [2u8, b'a', b'b', b'c', (4 << 5) as u8, 2];
        assert_eq!(decompress(&stream, 9).unwrap(), b"abcabcabc");
        assert!(decompress(&stream, 8).is_err());
        assert!(decompress(&[(1 << 5) as u8, 5], 3)
            .unwrap_err()
            .contains("back-reference"));
        assert!(decompress(&[5, 1, 2], 6)
            .unwrap_err()
            .contains("past the end"));
        assert_eq!(decompress(&compress(b""), 0).unwrap(), b"");
        assert_eq!(decompress(&compress(b"xy"), 2).unwrap(), b"xy");
    }
}
