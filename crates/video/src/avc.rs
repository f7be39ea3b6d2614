//! H.264 bitstream framing: Annex-B (start codes, what OpenH264 reads and writes) ⇄ AVCC
//! (length-prefixed NAL units, what MP4 'avc1' samples hold; the SPS/PPS live in the 'avcC' box).

/// NAL unit type of a sequence parameter set.
pub(crate) const NAL_SPS: u8 = 7;
/// NAL unit type of a picture parameter set.
pub(crate) const NAL_PPS: u8 = 8;
/// NAL unit type of an IDR slice.
pub(crate) const NAL_IDR: u8 = 5;

/// The Annex-B start code used when converting to Annex-B.
const START_CODE: [u8; 4] = [0, 0, 0, 1];

/// The `nal_unit_type` of a NAL unit (without start code), or `None` for an empty one.
pub(crate) fn nal_type(nal: &[u8]) -> Option<u8> {
    nal.first().map(|b| b & 0x1f)
}

/// Splits an Annex-B byte stream into NAL units (start codes of 3 or 4 bytes removed).
///
/// Bytes before the first start code are ignored; trailing zero bytes of a NAL unit (the
/// leading zero of a following 4-byte start code) are trimmed.
pub(crate) fn split_annex_b(stream: &[u8]) -> Vec<&[u8]> {
    let mut starts = Vec::new(); // (start code position, payload position)
    let mut i = 0;
    while i + 3 <= stream.len() {
        if stream[i] == 0 && stream[i + 1] == 0 && stream[i + 2] == 1 {
            starts.push((i, i + 3));
            i += 3;
        } else {
            i += 1;
        }
    }
    let mut nals = Vec::with_capacity(starts.len());
    for (k, &(_, payload)) in starts.iter().enumerate() {
        let end = starts.get(k + 1).map_or(stream.len(), |&(sc, _)| sc);
        let mut nal = &stream[payload..end];
        while let [rest @ .., 0] = nal {
            nal = rest;
        }
        if !nal.is_empty() {
            nals.push(nal);
        }
    }
    nals
}

/// Appends `nals` to `out` as AVCC: each NAL unit preceded by its 4-byte big-endian length.
///
/// Returns `None` if a NAL unit is larger than 4 GiB (cannot be framed).
pub(crate) fn write_avcc(nals: &[&[u8]], out: &mut Vec<u8>) -> Option<()> {
    for nal in nals {
        let len = u32::try_from(nal.len()).ok()?;
        out.extend_from_slice(&len.to_be_bytes());
        out.extend_from_slice(nal);
    }
    Some(())
}

/// Appends an AVCC sample (NAL units with `length_size`-byte big-endian lengths) to `out` in
/// Annex-B form. Returns a description of the problem if the lengths overrun the sample.
pub(crate) fn avcc_to_annex_b(
    sample: &[u8],
    length_size: usize,
    out: &mut Vec<u8>,
) -> Result<(), String> {
    if !(1..=4).contains(&length_size) {
        return Err(format!("invalid NAL length size {length_size}"));
    }
    let mut rest = sample;
    while !rest.is_empty() {
        if rest.len() < length_size {
            return Err(format!(
                "{} stray bytes after the last NAL unit",
                rest.len()
            ));
        }
        let (len_bytes, tail) = rest.split_at(length_size);
        let len = len_bytes
            .iter()
            .fold(0usize, |acc, &b| (acc << 8) | usize::from(b));
        if len > tail.len() {
            return Err(format!(
                "NAL unit of {len} bytes overruns the sample ({} left)",
                tail.len()
            ));
        }
        let (nal, tail) = tail.split_at(len);
        out.extend_from_slice(&START_CODE);
        out.extend_from_slice(nal);
        rest = tail;
    }
    Ok(())
}

/// Appends one parameter-set NAL unit to `out` in Annex-B form.
pub(crate) fn push_annex_b(nal: &[u8], out: &mut Vec<u8>) {
    out.extend_from_slice(&START_CODE);
    out.extend_from_slice(nal);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_three_and_four_byte_start_codes() {
        let stream = [
            0, 0, 0, 1, 0x67, 1, 2, 0, 0, 1, 0x68, 3, 0, 0, 0, 1, 0x65, 4, 5, 0,
        ];
        let nals = split_annex_b(&stream);
        assert_eq!(
            nals,
            vec![&[0x67, 1, 2][..], &[0x68, 3][..], &[0x65, 4, 5][..]]
        );
        assert_eq!(
            nals.iter().map(|n| nal_type(n)).collect::<Vec<_>>(),
            [Some(7), Some(8), Some(5)]
        );
        assert!(split_annex_b(&[1, 2, 3]).is_empty());
    }

    #[test]
    fn avcc_round_trip() {
        let nals: [&[u8]; 2] = [&[0x65, 1, 2, 3], &[0x41, 9]];
        let mut avcc = Vec::new();
        write_avcc(&nals, &mut avcc).expect("small NAL units");
        assert_eq!(avcc, [0, 0, 0, 4, 0x65, 1, 2, 3, 0, 0, 0, 2, 0x41, 9]);
        let mut annex_b = Vec::new();
        avcc_to_annex_b(&avcc, 4, &mut annex_b).expect("well-formed");
        assert_eq!(split_annex_b(&annex_b), nals.to_vec());
    }

    #[test]
    fn avcc_overrun_is_an_error() {
        let mut out = Vec::new();
        assert!(avcc_to_annex_b(&[0, 0, 0, 9, 1, 2], 4, &mut out).is_err());
        assert!(avcc_to_annex_b(&[0, 0], 4, &mut out).is_err());
        assert!(avcc_to_annex_b(&[1, 0x65], 1, &mut out).is_ok());
        assert!(avcc_to_annex_b(&[1, 0x65], 0, &mut out).is_err());
    }
}
