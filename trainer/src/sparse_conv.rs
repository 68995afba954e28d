//! The CNN's first layer over the occupancy grids (convolution and ReLU) as
//! a scatter of the nonzero cells, a candle custom op with its own backward
//! pass.
//!
//! Done as im2col + matmul (like the other layers), the first layer gathered
//! 24,300 floats per sample (324 positions × a 75-cell patch) and its
//! backward also formed the gradient of that gathered matrix, which nothing
//! uses (the grids are inputs): together about a quarter of the learner's
//! time. The grids are mostly empty (about 8 % of the cells are set) and
//! each cell lies in at most ⌈k/stride⌉² output positions, so adding weight
//! rows for the set cells costs a few percent of that. The bias is added in
//! the same pass (and its gradient summed in the backward one), and so is
//! the ReLU (its output is the layer's largest tensor: fused, neither pass
//! makes another copy of it). The result is the same convolution (up to the
//! order of float summation); the exported ONNX graph keeps the gather form.

use candle_core::{CpuStorage, CustomOp3, Layout, Result, Shape, Tensor};

use crate::ops::{contiguous, with_values, ConvGeometry};

/// One convolution of `[B, channels·size·size]` u8 grids (channel-major)
/// with a weight `[channels·k·k, filters]` and a bias `[filters]`, then
/// ReLU → `[B, filters·out·out]` (channel-major). Cell values multiply the
/// weights (0/1 grids add them).
#[derive(Clone, Copy, Debug)]
pub struct SparseConv {
    /// The convolution's shape.
    pub geometry: ConvGeometry,
    /// Filters.
    pub filters: usize,
}

impl SparseConv {
    /// Output rows (or columns) a cell at `pos` falls in, with its offset in
    /// the kernel: `(o, pos − o·stride)`.
    fn covering(&self, pos: usize) -> impl Iterator<Item = (usize, usize)> {
        let (k, s) = (self.geometry.kernel, self.geometry.stride);
        let first = (pos + 1).saturating_sub(k).div_ceil(s);
        let last = (pos / s).min(self.geometry.out() - 1);
        (first..=last).map(move |o| (o, pos - o * s))
    }

    /// Calls `f(weight row, output position, value)` for every output
    /// position the cell `cell` (of value `v`) falls in.
    #[inline(always)]
    fn visit(&self, cell: usize, v: u8, f: &mut impl FnMut(usize, usize, f32)) {
        let (size, k, out) = (self.geometry.size, self.geometry.kernel, self.geometry.out());
        let (c, y, x) = (cell / (size * size), cell / size % size, cell % size);
        for (oy, ky) in self.covering(y) {
            for (ox, kx) in self.covering(x) {
                f((c * k + ky) * k + kx, oy * out + ox, f32::from(v));
            }
        }
    }

    /// Calls `f(weight row, output position, cell value)` for every set cell
    /// of one sample's grids and every output position it falls in.
    fn for_each_tap(&self, grids: &[u8], mut f: impl FnMut(usize, usize, f32)) {
        // Most cells are empty: eight at a time, visiting only the set ones
        // (the high bit of each nonzero byte, found without a branch per cell).
        const LOW7: u64 = 0x7f7f_7f7f_7f7f_7f7f;
        let mut words = grids.chunks_exact(8);
        for (w, word) in (&mut words).enumerate() {
            let mut bytes = [0u8; 8];
            bytes.copy_from_slice(word);
            let x = u64::from_le_bytes(bytes);
            let mut set = ((x & LOW7).wrapping_add(LOW7) | x) & !LOW7;
            while set != 0 {
                let i = set.trailing_zeros() as usize / 8;
                self.visit(w * 8 + i, word[i], &mut f);
                set &= set - 1;
            }
        }
        let done = grids.len() - words.remainder().len();
        for (i, &v) in words.remainder().iter().enumerate() {
            if v != 0 {
                self.visit(done + i, v, &mut f);
            }
        }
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
        let p = g.positions();
        if grids.len() % g.cells() != 0 || w.len() != g.patch() * f || bias.len() != f {
            candle_core::bail!(
                "sparse conv: shapes {:?}, {:?} and {:?} do not fit {self:?}",
                l1.dims(),
                l2.dims(),
                l3.dims()
            )
        }
        let b = grids.len() / g.cells();
        let mut y = vec![0f32; b * f * p];
        // One sample's sums, position-major (weight rows are contiguous).
        let mut acc = vec![0f32; p * f];
        for (gs, yb) in grids.chunks_exact(g.cells()).zip(y.chunks_exact_mut(f * p)) {
            for sums in acc.chunks_exact_mut(f) {
                sums.copy_from_slice(bias);
            }
            self.for_each_tap(gs, |row, pos, v| {
                for (a, wv) in acc[pos * f..(pos + 1) * f].iter_mut().zip(&w[row * f..(row + 1) * f]) {
                    *a += v * wv;
                }
            });
            for (pos, sums) in acc.chunks_exact(f).enumerate() {
                for (fi, &s) in sums.iter().enumerate() {
                    yb[fi * p + pos] = s.max(0.0);
                }
            }
        }
        Ok((CpuStorage::F32(y), Shape::from((b, f * p))))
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
        let (f, p) = (self.filters, self.geometry.positions());
        let mut dw = vec![0f32; w.elem_count()];
        let mut db = vec![0f32; f];
        let mut dyt = vec![0f32; p * f];
        let (cells, block) = (self.geometry.cells(), f * p);
        with_values(grids, "sparse conv grids", |g: &[u8]| {
            with_values(res, "sparse conv output", |y: &[f32]| {
                with_values(grad, "sparse conv grad", |dy: &[f32]| {
                    let samples = g
                        .chunks_exact(cells)
                        .zip(y.chunks_exact(block))
                        .zip(dy.chunks_exact(block));
                    for ((gs, yb), dyb) in samples {
                        for (fi, (row, out)) in dyb.chunks_exact(p).zip(yb.chunks_exact(p)).enumerate() {
                            let mut sum = 0.0;
                            for (pos, (&d, &o)) in row.iter().zip(out).enumerate() {
                                let d = if o > 0.0 { d } else { 0.0 };
                                sum += d;
                                dyt[pos * f + fi] = d;
                            }
                            db[fi] += sum;
                        }
                        self.for_each_tap(gs, |row, pos, v| {
                            for (d, &gv) in dw[row * f..(row + 1) * f].iter_mut().zip(&dyt[pos * f..(pos + 1) * f]) {
                                *d += v * gv;
                            }
                        });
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
    use crate::ops::Im2col;
    use candle_core::{DType, Device, Var};

    /// The same convolution and ReLU as im2col + matmul + bias, in candle ops.
    fn dense(op: &SparseConv, grids: &Tensor, w: &Tensor, bias: &Tensor) -> Result<Tensor> {
        let (b, p) = (grids.dim(0)?, op.geometry.positions());
        Im2col(op.geometry)
            .forward(&grids.to_dtype(DType::F32)?)?
            .matmul(w)?
            .broadcast_add(bias)?
            .reshape((b, p, op.filters))?
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b, op.filters * p))?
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
    fn a_cell_falls_in_every_output_position_whose_window_holds_it() {
        let op = SparseConv {
            geometry: ConvGeometry {
                channels: 1,
                size: 57,
                kernel: 5,
                stride: 3,
            },
            filters: 1,
        };
        // Windows start at 0, 3, …, 51: cell 0 is only in the first, cell 4
        // in the first two (offsets 4 and 1), cell 55 only in the last
        // (offset 4), and cell 56 in none (no padding).
        assert_eq!(op.covering(0).collect::<Vec<_>>(), vec![(0, 0)]);
        assert_eq!(op.covering(4).collect::<Vec<_>>(), vec![(0, 4), (1, 1)]);
        assert_eq!(op.covering(55).collect::<Vec<_>>(), vec![(17, 4)]);
        assert_eq!(op.covering(56).count(), 0);
    }
}
