//! The CNN's first layer over the occupancy grids (convolution and ReLU)
//! over the grids' set cells only, a candle custom op with its own backward
//! pass.
//!
//! Done as im2col + matmul (like the other layers), the first layer gathered
//! 24,300 floats per sample (324 positions × a 75-cell patch) and its
//! backward also formed the gradient of that gathered matrix, which nothing
//! uses (the grids are inputs): together about a quarter of the learner's
//! time. The grids are mostly empty (about 8 % of the cells are set), so
//! each sample's rows are first turned into bit masks, and each output
//! position adds the weight rows of the set cells in its window, found by
//! shifting and masking those bits. The sums stay in registers (a filter
//! count known at compile time, 8 or 16): scattering every set cell
//! into the positions it falls in instead, as this op first did, chained
//! each position's read-modify-write through memory and ran at about a
//! third of the speed. The bias is added in the same pass (and its gradient
//! summed in the backward one), and so is the ReLU (its output is the
//! layer's largest tensor: fused, neither pass makes another copy of it).
//! The result is the same convolution (up to the order of float summation);
//! the exported ONNX graph keeps the gather form.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

use crate::ops::{contiguous, with_values, ConvGeometry};

/// One convolution of `[B, channels·size·size]` u8 grids (channel-major)
/// with a weight `[channels·k·k, filters]` and a bias `[filters]`, then
/// ReLU → `[B, out·out·filters]` (position-major: each position's filters
/// side by side, the layout [`crate::ops::Im2col`] reads). Cell values multiply the
/// weights (0/1 grids add them). Grids up to 64 cells a side, kernels up
/// to 5; 8 or 16 filters (the actor's first layer and the critic's).
#[derive(Clone, Copy, Debug)]
pub struct SparseConv {
    /// The convolution's shape.
    pub geometry: ConvGeometry,
    /// Filters.
    pub filters: usize,
}

/// The filter counts the op is compiled for (its sums live in a
/// fixed-size array).
#[derive(Clone, Copy)]
enum Filters {
    Eight,
    Sixteen,
}

/// Where each of a channel's k × k window cells lies relative to the
/// window's first cell in the grid (`ky·size + kx`), looked up per set cell
/// instead of divided out.
struct PatchCells {
    offset: [usize; 32],
}

impl PatchCells {
    fn new(g: ConvGeometry) -> Self {
        let mut offset = [0; 32];
        for (r, o) in offset.iter_mut().enumerate().take(g.kernel * g.kernel) {
            *o = r / g.kernel * g.size + r % g.kernel;
        }
        Self { offset }
    }
}

impl SparseConv {
    fn filters_kind(&self) -> Result<Filters> {
        if self.geometry.size > 64 || self.geometry.kernel > 5 {
            candle_core::bail!(
                "sparse conv: grids of {} cells a side, kernel {} (at most 64 and 5)",
                self.geometry.size,
                self.geometry.kernel
            )
        }
        match self.filters {
            8 => Ok(Filters::Eight),
            16 => Ok(Filters::Sixteen),
            f => candle_core::bail!("sparse conv: {f} filters (8 or 16)"),
        }
    }

    /// One sample's rows as bit masks: bit x of `rows[c·size + y]` is set
    /// when cell (c, y, x) is nonzero.
    fn row_bits(&self, grids: &[u8], rows: &mut [u64]) {
        // The high bit of each nonzero byte, then those 8 bits gathered
        // into one byte by a multiply (byte i lands on bit 56 + i).
        const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
        const GATHER: u64 = 0x0102_0408_1020_4080;
        for (row, cells) in rows.iter_mut().zip(grids.chunks_exact(self.geometry.size)) {
            let mut bits = 0u64;
            let mut words = cells.chunks_exact(8);
            for (j, word) in (&mut words).enumerate() {
                let mut bytes = [0u8; 8];
                bytes.copy_from_slice(word);
                let x = u64::from_le_bytes(bytes);
                let high = ((x & LOW7).wrapping_add(LOW7) | x) & !LOW7;
                bits |= ((high >> 7).wrapping_mul(GATHER) >> 56) << (8 * j);
            }
            let done = cells.len() - words.remainder().len();
            for (i, &v) in words.remainder().iter().enumerate() {
                bits |= u64::from(v != 0) << (done + i);
            }
            *row = bits;
        }
    }

    /// Calls `f(weight row, cell value)` for every set cell in the window
    /// of output position (`oy`, `ox`), given the sample's `grids`, their
    /// [`Self::row_bits`] and the op's [`PatchCells`]. Each channel's
    /// k × k window is put together as one mask first, so the loop that
    /// visits the set cells ends once per channel, not once per row.
    #[inline(always)]
    fn for_each_in_window(
        &self,
        cells: &PatchCells,
        grids: &[u8],
        rows: &[u64],
        (oy, ox): (usize, usize),
        mut f: impl FnMut(usize, f32),
    ) {
        let ConvGeometry {
            channels,
            size,
            kernel: k,
            stride: s,
        } = self.geometry;
        let mask = (1u64 << k) - 1;
        for c in 0..channels {
            let mut patch = 0u32;
            for ky in 0..k {
                let window = (rows[c * size + oy * s + ky] >> (ox * s)) & mask;
                patch |= (window as u32) << (ky * k);
            }
            let origin = (c * size + oy * s) * size + ox * s;
            while patch != 0 {
                let r = patch.trailing_zeros() as usize;
                f(c * k * k + r, f32::from(grids[origin + cells.offset[r]]));
                patch &= patch - 1;
            }
        }
    }

    /// The forward pass of every sample with `F` filters.
    fn forward_all<const F: usize>(&self, grids: &[u8], w: &[f32], bias: &[f32]) -> Vec<f32> {
        let g = self.geometry;
        let (p, out) = (g.positions(), g.out());
        let mut bias_f = [0f32; F];
        bias_f.copy_from_slice(bias);
        let cells = PatchCells::new(g);
        let mut rows = vec![0u64; g.channels * g.size];
        let mut y = vec![0f32; grids.len() / g.cells() * F * p];
        for (gs, yb) in grids.chunks_exact(g.cells()).zip(y.chunks_exact_mut(F * p)) {
            self.row_bits(gs, &mut rows);
            for oy in 0..out {
                for ox in 0..out {
                    let mut acc = bias_f;
                    self.for_each_in_window(&cells, gs, &rows, (oy, ox), |row, v| {
                        for (a, wv) in acc.iter_mut().zip(&w[row * F..(row + 1) * F]) {
                            *a += v * wv;
                        }
                    });
                    let pos = oy * out + ox;
                    for (yv, a) in yb[pos * F..(pos + 1) * F].iter_mut().zip(acc) {
                        *yv = a.max(0.0);
                    }
                }
            }
        }
        y
    }

    /// The weight and bias gradients over every sample with `F` filters,
    /// from the grids, the op's output `y` (for the ReLU) and its gradient `dy`.
    fn backward_all<const F: usize>(&self, grids: &[u8], y: &[f32], dy: &[f32], dw: &mut [f32], db: &mut [f32]) {
        let g = self.geometry;
        let (p, out) = (g.positions(), g.out());
        let cells = PatchCells::new(g);
        let mut rows = vec![0u64; g.channels * g.size];
        let samples = grids
            .chunks_exact(g.cells())
            .zip(y.chunks_exact(F * p))
            .zip(dy.chunks_exact(F * p));
        let mut db_f = [0f32; F];
        for ((gs, yb), dyb) in samples {
            self.row_bits(gs, &mut rows);
            for oy in 0..out {
                for ox in 0..out {
                    let pos = oy * out + ox;
                    let mut d = [0f32; F];
                    let at = pos * F..(pos + 1) * F;
                    for ((di, &yv), &dyv) in d.iter_mut().zip(&yb[at.clone()]).zip(&dyb[at]) {
                        if yv > 0.0 {
                            *di = dyv;
                        }
                    }
                    if d.iter().all(|&di| di == 0.0) {
                        continue;
                    }
                    for (b, di) in db_f.iter_mut().zip(d) {
                        *b += di;
                    }
                    self.for_each_in_window(&cells, gs, &rows, (oy, ox), |row, v| {
                        for (dwv, di) in dw[row * F..(row + 1) * F].iter_mut().zip(d) {
                            *dwv += v * di;
                        }
                    });
                }
            }
        }
        db.copy_from_slice(&db_f);
    }

    /// Applies it (ReLU included): `grids` u8 `[B, channels·size·size]`, `w` f32
    /// `[channels·k·k, filters]`, `b` f32 `[filters]`.
    pub fn forward(&self, grids: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
        grids.apply_op3(w, b, *self)
    }
}

impl CustomOp3 for SparseConv {
    fn name(&self) -> &'static str {
        "towline-sparse-conv"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (CpuStorage::U8(grids), CpuStorage::F32(w), CpuStorage::F32(bias)) = (s1, s2, s3) else {
            candle_core::bail!("sparse conv: needs u8 grids and an f32 weight and bias")
        };
        let grids = contiguous(grids, l1, "sparse conv grids")?;
        let (w, bias) = (
            contiguous(w, l2, "sparse conv weight")?,
            contiguous(bias, l3, "sparse conv bias")?,
        );
        let (g, f) = (self.geometry, self.filters);
        if grids.len() % g.cells() != 0 || w.len() != g.patch() * f || bias.len() != f {
            candle_core::bail!(
                "sparse conv: shapes {:?}, {:?} and {:?} do not fit {self:?}",
                l1.dims(),
                l2.dims(),
                l3.dims()
            )
        }
        let y = match self.filters_kind()? {
            Filters::Eight => self.forward_all::<8>(grids, w, bias),
            Filters::Sixteen => self.forward_all::<16>(grids, w, bias),
        };
        let b = grids.len() / g.cells();
        Ok((CpuStorage::F32(y), Shape::from((b, f * g.positions()))))
    }

    /// No gradient for the grids (inputs); the weight's is the sum over
    /// samples of each set cell's value times the output gradient where it
    /// fell, the bias's the sum of the output gradient over samples and
    /// positions, both with the gradient zeroed where the ReLU cut.
    fn bwd(
        &self,
        grids: &Tensor,
        w: &Tensor,
        bias: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let kind = self.filters_kind()?;
        let mut dw = vec![0f32; w.elem_count()];
        let mut db = vec![0f32; self.filters];
        with_values(grids, "sparse conv grids", |g: &[u8]| {
            with_values(res, "sparse conv output", |y: &[f32]| {
                with_values(grad, "sparse conv grad", |dy: &[f32]| {
                    match kind {
                        Filters::Eight => self.backward_all::<8>(g, y, dy, &mut dw, &mut db),
                        Filters::Sixteen => self.backward_all::<16>(g, y, dy, &mut dw, &mut db),
                    }
                    Ok(())
                })
            })
        })?;
        Ok((
            None,
            Some(Tensor::from_vec(dw, w.dims(), w.device())?),
            Some(Tensor::from_vec(db, bias.dims(), bias.device())?),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    /// The same convolution and ReLU as a gather + matmul + bias, in candle ops.
    fn dense(op: &SparseConv, grids: &Tensor, w: &Tensor, bias: &Tensor) -> Result<Tensor> {
        let (b, p, g) = (grids.dim(0)?, op.geometry.positions(), op.geometry);
        let idx = Tensor::from_vec(g.gather_index(), p * g.patch(), grids.device())?;
        grids
            .to_dtype(DType::F32)?
            .index_select(&idx, 1)?
            .reshape((b * p, g.patch()))?
            .matmul(w)?
            .broadcast_add(bias)?
            .reshape((b, p * op.filters))?
            .relu()
    }

    #[test]
    fn equals_the_dense_convolution_and_relu_forward_and_in_the_weight_and_bias_gradients() -> Result<()> {
        let dev = Device::Cpu;
        // The first layer of the actor (3 × 57², [5, 8, 3]) and of a
        // two-robot critic, on grids with ~10 % of cells set and some 2s.
        for (channels, filters) in [(3, 8), (6, 16)] {
            let op = SparseConv {
                geometry: ConvGeometry {
                    channels,
                    size: 57,
                    kernel: 5,
                    stride: 3,
                },
                filters,
            };
            let b = 4;
            let u = Tensor::rand(0f32, 1.0, (b, channels * 57 * 57), &dev)?;
            let grids = (u.ge(0.9)?.to_dtype(DType::F32)? + u.ge(0.98)?.to_dtype(DType::F32)?)?.to_dtype(DType::U8)?;
            let w = Var::from_tensor(&Tensor::randn(0f32, 1.0, (channels * 25, filters), &dev)?)?;
            let bias = Var::from_tensor(&Tensor::randn(0f32, 1.0, filters, &dev)?)?;
            let probe = Tensor::randn(0f32, 1.0, (b, filters * 18 * 18), &dev)?;
            let sparse = op.forward(&grids, w.as_tensor(), bias.as_tensor())?;
            let reference = dense(&op, &grids, w.as_tensor(), bias.as_tensor())?;
            assert_eq!(sparse.dims(), &[b, filters * 18 * 18]);
            let diff = (&sparse - &reference)?
                .abs()?
                .flatten_all()?
                .max(0)?
                .to_scalar::<f32>()?;
            assert!(diff < 1e-4, "forward differs by {diff}");
            let gs = (&sparse * &probe)?.sum_all()?.backward()?;
            let gd = (&reference * &probe)?.sum_all()?.backward()?;
            for v in [&w, &bias] {
                let (s, d) = (gs.get(v.as_tensor()).unwrap(), gd.get(v.as_tensor()).unwrap());
                let scale = d.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                let diff = (s - d)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert!(
                    scale > 1.0 && diff < 1e-4 * scale,
                    "gradient differs by {diff} (of {scale})"
                );
            }
        }
        Ok(())
    }

    #[test]
    fn row_bits_mark_exactly_the_nonzero_cells_of_each_row() {
        let op = SparseConv {
            geometry: ConvGeometry {
                channels: 2,
                size: 57,
                kernel: 5,
                stride: 3,
            },
            filters: 8,
        };
        let mut grids = vec![0u8; 2 * 57 * 57];
        // Row 0: both ends of the first word, the start of the second, the
        // last full word's end and the lone remainder cell; a 2 in channel 1.
        for x in [0, 7, 8, 55, 56] {
            grids[x] = 1;
        }
        grids[57 * 57 + 3 * 57 + 30] = 2;
        let mut rows = vec![u64::MAX; 2 * 57];
        op.row_bits(&grids, &mut rows);
        assert_eq!(rows[0], (1 << 0) | (1 << 7) | (1 << 8) | (1 << 55) | (1 << 56));
        assert_eq!(rows[57 + 3], 1 << 30);
        assert_eq!(rows.iter().filter(|&&r| r != 0).count(), 2);
    }

    #[test]
    fn other_filter_counts_are_an_error_not_a_wrong_result() {
        let op = SparseConv {
            geometry: ConvGeometry {
                channels: 1,
                size: 9,
                kernel: 3,
                stride: 3,
            },
            filters: 4,
        };
        let dev = Device::Cpu;
        let grids = Tensor::zeros((1, 81), DType::U8, &dev).unwrap();
        let w = Tensor::zeros((9, 4), DType::F32, &dev).unwrap();
        let b = Tensor::zeros(4, DType::F32, &dev).unwrap();
        let err = op.forward(&grids, &w, &b).unwrap_err().to_string();
        assert!(err.contains("4 filters"), "{err}");
    }
}
