//! The seat plane's conversions between the wire (`towline.v1`) and the
//! contract's types: observations (grids packed 8 cells per byte) and
//! velocity commands. The server and every agent share them.

use towline_proto::v1 as pb;

use crate::ids::RobotId;
use crate::observation::{Observation, GRID_CELLS, GRID_CHANNELS, GRID_RESOLUTION, GRID_SIZE, VECTOR_DIM};
use crate::twist::Twist;

/// Packs 0/1 cells, 8 per byte, least significant bit first. Eight cells
/// at a time: a multiply gathers the low bit of each byte of a word.
pub fn pack_bits(cells: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(cells.len().div_ceil(8));
    pack_bits_into(cells, &mut out);
    out
}

/// The low bits of eight 0/1 cells as one byte, cell k at bit k: a multiply
/// gathers the low bit of each byte of a word.
pub fn pack8(cells: &[u8]) -> u8 {
    let mut word = [0u8; 8];
    word.copy_from_slice(cells);
    let w = u64::from_le_bytes(word) & 0x0101_0101_0101_0101;
    (w.wrapping_mul(0x0102_0408_1020_4080) >> 56) as u8
}

/// [`pack_bits`], appended to `out`.
pub fn pack_bits_into(cells: &[u8], out: &mut Vec<u8>) {
    let mut chunks = cells.chunks_exact(8);
    for c in &mut chunks {
        out.push(pack8(c));
    }
    let rest = chunks.remainder();
    if !rest.is_empty() {
        out.push(rest.iter().enumerate().fold(0u8, |b, (k, &c)| b | ((c & 1) << k)));
    }
}

/// Bytes of one robot's grids packed by [`pack_bits`] (Observation.grids,
/// and each block of BatchState.grids).
pub const PACKED_GRID_BYTES: usize = (GRID_CHANNELS * GRID_CELLS).div_ceil(8);

/// Each byte's 8 bits as 8 cells, least significant first.
const UNPACKED: [[u8; 8]; 256] = {
    let mut t = [[0u8; 8]; 256];
    let mut b = 0;
    while b < 256 {
        let mut k = 0;
        while k < 8 {
            t[b][k] = ((b >> k) & 1) as u8;
            k += 1;
        }
        b += 1;
    }
    t
};

/// Unpacks `n` cells packed by [`pack_bits`] (missing bytes read as 0).
pub fn unpack_bits(bytes: &[u8], n: usize) -> Vec<u8> {
    let mut out = Vec::with_capacity(n);
    unpack_bits_into(bytes, n, &mut out);
    out
}

/// [`unpack_bits`], appended to `out`.
pub fn unpack_bits_into(bytes: &[u8], n: usize, out: &mut Vec<u8>) {
    let start = out.len();
    for &b in bytes.iter().take(n.div_ceil(8)) {
        out.extend_from_slice(&UNPACKED[b as usize]);
    }
    out.resize(start + n, 0);
}

/// An observation on the wire.
pub fn observation(o: &Observation, tick: u64, time: f32) -> pb::Observation {
    pb::Observation {
        robot_id: o.robot.0,
        tick,
        time,
        vector: o.vector.to_vec(),
        grids: pack_bits(&o.grids).into(),
        grid_channels: GRID_CHANNELS as u32,
        grid_size: GRID_SIZE as u32,
        grid_resolution: GRID_RESOLUTION,
    }
}

/// An observation from the wire (checked for size).
pub fn observation_from(o: &pb::Observation) -> Result<Observation, String> {
    if o.vector.len() != VECTOR_DIM {
        return Err(format!(
            "observation.vector: {} values, expected {}",
            o.vector.len(),
            VECTOR_DIM
        ));
    }
    let n = GRID_CHANNELS * GRID_CELLS;
    if o.grids.len() != PACKED_GRID_BYTES {
        return Err(format!(
            "observation.grids: {} bytes, expected {PACKED_GRID_BYTES}",
            o.grids.len()
        ));
    }
    let mut vector = [0.0; VECTOR_DIM];
    vector.copy_from_slice(&o.vector);
    Ok(Observation {
        robot: RobotId(o.robot_id),
        vector,
        grids: unpack_bits(&o.grids, n),
    })
}

/// A twist from the wire (unset = zero).
pub fn twist_from(t: Option<&pb::Twist>) -> Twist {
    t.map(|t| Twist {
        forward: t.forward,
        lateral: t.lateral,
        yaw_rate: t.yaw_rate,
    })
    .unwrap_or_default()
}

/// A twist on the wire.
pub fn twist(t: &Twist) -> pb::Twist {
    pb::Twist {
        forward: t.forward,
        lateral: t.lateral,
        yaw_rate: t.yaw_rate,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bit_packing_round_trips() {
        let cells: Vec<u8> = (0..GRID_CHANNELS * GRID_CELLS)
            .map(|k| ((k * 7) % 5 == 0) as u8)
            .collect();
        let packed = pack_bits(&cells);
        assert_eq!(packed.len(), 1219);
        assert_eq!(unpack_bits(&packed, cells.len()), cells);
        assert_eq!(pack_bits(&[1, 0, 0, 0, 0, 0, 0, 1, 1]), vec![0b1000_0001, 1]);
        // Unpacking appends exactly n cells after what is there.
        let mut out = vec![7];
        unpack_bits_into(&[0b1000_0001, 1], 9, &mut out);
        assert_eq!(out, vec![7, 1, 0, 0, 0, 0, 0, 0, 1, 1]);
        assert_eq!(unpack_bits(&[0b0000_0010], 3), vec![0, 1, 0]);
    }
}
