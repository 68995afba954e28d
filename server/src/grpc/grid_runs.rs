//! The training plane's grid format: each robot's grids as the runs of set
//! cells along their rows, three bytes a run — `[row, first column,
//! length]`, the row counted across channels (channel · 57 + row). The
//! grids are ~5 % set in ~54 runs per robot, so a 64 × 4 batch's grids are
//! ~42 KB instead of 312 KB as bits, and decoding is a fill per run
//! (docs/protocol.md, "Training plane").

use crate::world::observe::{GRID_CELLS, GRID_CHANNELS, GRID_SIZE};
use towline_core::seat_plane::pack8;

/// Bytes of one run on the wire.
pub const RUN_BYTES: usize = 3;

/// Rows of one robot's grids, all channels.
const ROWS: usize = GRID_CHANNELS * GRID_SIZE;

// A row index fits a byte and a row fits a u64 mask.
const _: () = assert!(ROWS <= 256 && GRID_SIZE < 64);

/// Appends the runs of one robot's grids (`GRID_CHANNELS · GRID_CELLS`
/// 0/1 cells, channel-major then row-major) to `out`; returns how many.
pub fn encode_into(cells: &[u8], out: &mut Vec<u8>) -> u32 {
    let mut count = 0;
    for (row, line) in cells.chunks_exact(GRID_SIZE).take(ROWS).enumerate() {
        let mut mask = row_mask(line);
        while mask != 0 {
            let start = mask.trailing_zeros();
            let len = (!(mask >> start)).trailing_zeros();
            out.extend_from_slice(&[row as u8, start as u8, len as u8]);
            mask &= !(((1u64 << len) - 1) << start);
            count += 1;
        }
    }
    count
}

/// One row's cells as a bit mask, cell k at bit k (eight cells at a time).
fn row_mask(line: &[u8]) -> u64 {
    let mut mask = 0u64;
    let mut chunks = line.chunks_exact(8);
    for (k, c) in (&mut chunks).enumerate() {
        mask |= u64::from(pack8(c)) << (8 * k);
    }
    let first = line.len() - chunks.remainder().len();
    for (j, &c) in chunks.remainder().iter().enumerate() {
        mask |= u64::from(c & 1) << (first + j);
    }
    mask
}

/// Appends the cells of `counts.len()` robots (`counts[i]` runs each, in
/// order, from `runs`) to `out`, as 0/1 bytes. A run outside the grid or a
/// count that does not match the bytes is an error naming it.
pub fn decode_into(runs: &[u8], counts: &[u32], out: &mut Vec<u8>) -> Result<(), String> {
    let total: usize = counts.iter().map(|&c| c as usize).sum();
    if total * RUN_BYTES != runs.len() {
        return Err(format!(
            "grid_runs: {} bytes, expected {} for the {total} runs of grid_run_counts",
            runs.len(),
            total * RUN_BYTES
        ));
    }
    let cells = GRID_CHANNELS * GRID_CELLS;
    out.reserve(counts.len() * cells);
    let mut next = runs.chunks_exact(RUN_BYTES).enumerate();
    for &count in counts {
        let base = out.len();
        out.resize(base + cells, 0);
        for (k, run) in next.by_ref().take(count as usize) {
            let (row, start, len) = (run[0] as usize, run[1] as usize, run[2] as usize);
            if row >= ROWS || len == 0 || start + len > GRID_SIZE {
                return Err(format!(
                    "grid_runs[{k}]: row {row}, columns {start}..{} is outside {ROWS} rows of {GRID_SIZE}",
                    start + len
                ));
            }
            let at = base + row * GRID_SIZE + start;
            out[at..at + len].fill(1);
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_pcg::Pcg64;

    const CELLS: usize = GRID_CHANNELS * GRID_CELLS;

    #[test]
    fn runs_round_trip_random_grids_and_the_row_edges() {
        let mut rng = Pcg64::seed_from_u64(7);
        let mut grids: Vec<Vec<u8>> = [0.0, 0.05, 0.5, 1.0]
            .iter()
            .map(|&p| (0..CELLS).map(|_| u8::from(rng.random_bool(p))).collect())
            .collect();
        // A run on each end of a row, and one across a word boundary.
        let mut edges = vec![0u8; CELLS];
        edges[0] = 1;
        edges[GRID_SIZE - 1] = 1;
        edges[GRID_SIZE + 6..GRID_SIZE + 10].fill(1);
        grids.push(edges);
        let mut runs = Vec::new();
        let counts: Vec<u32> = grids.iter().map(|g| encode_into(g, &mut runs)).collect();
        assert_eq!(counts[0], 0, "an empty grid has no runs");
        assert_eq!(counts[3], ROWS as u32, "a full grid is one run per row");
        assert_eq!(&runs[runs.len() - 9..], &[0, 0, 1, 0, 56, 1, 1, 6, 4]);
        let mut out = Vec::new();
        decode_into(&runs, &counts, &mut out).unwrap();
        assert_eq!(out, grids.concat());
    }

    #[test]
    fn a_run_outside_the_grid_or_a_short_buffer_is_named() {
        let mut out = Vec::new();
        let err = decode_into(&[0, 50, 8], &[1], &mut out).unwrap_err();
        assert!(err.starts_with("grid_runs[0]: row 0, columns 50..58"), "{err}");
        let err = decode_into(&[0, 0, 1, 171, 0, 1], &[2], &mut out).unwrap_err();
        assert!(err.starts_with("grid_runs[1]: row 171"), "{err}");
        let err = decode_into(&[0, 0, 1], &[2], &mut out).unwrap_err();
        assert!(err.contains("3 bytes, expected 6"), "{err}");
    }
}
