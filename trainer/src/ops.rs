//! Candle custom ops whose backward passes are cheaper than the generic ones
//! they replace (from a profile of the learner):
//!
//! * [`add_bias`]: `x [N, F] + b [F]`. As `broadcast_add`, the bias gradient
//!   was a strided `sum_keepdim` over the broadcast rows, a tenth of the
//!   learner's time; here it is a row-by-row sum.
//! * [`Im2col`]: the patches of a convolution over position-major input,
//!   `[B, S·S·C]` → `[B·P, k·k·C]`. As `index_select` with a gather index,
//!   the forward looked up an index per element and the backward
//!   (`index_add`) copied a zero tensor and scattered one element at a time,
//!   together a third of the learner's time; here both copy runs of a
//!   kernel row of every channel.
//! * [`add_bias_relu`]: a hidden layer's bias and ReLU in one pass each way.
//!   Candle's ReLU backward built a zero tensor, compared, converted the
//!   mask to floats and multiplied (four passes, 8 % of the time); here one
//!   pass keeps the gradient where the output is positive and sums the
//!   bias's.
//!
//! Both give exactly the values of the ops they replace, and their gradients
//! up to the order of float summation, which the tests check.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Storage, Tensor, WithDType};

/// The part of a storage's `data` a contiguous `layout` covers; `what`
/// names it in the error for a strided one.
pub(crate) fn contiguous<'a, T>(data: &'a [T], layout: &Layout, what: &str) -> Result<&'a [T]> {
    let (start, end) = layout
        .contiguous_offsets()
        .ok_or_else(|| candle_core::Error::Msg(format!("{what}: not contiguous")))?;
    Ok(&data[start..end])
}

/// Calls `f` with a tensor's values, read in place from its storage (a
/// strided tensor is made contiguous first). The backward passes read their
/// gradients so instead of copying them out with `to_vec1`, which was most
/// of the learner's memcpy time.
pub(crate) fn with_values<T: WithDType, R>(t: &Tensor, what: &str, f: impl FnOnce(&[T]) -> Result<R>) -> Result<R> {
    if !t.is_contiguous() {
        return with_values(&t.contiguous()?, what, f);
    }
    let (storage, layout) = t.storage_and_layout();
    let Storage::Cpu(cpu) = &*storage else {
        candle_core::bail!("{what}: needs a CPU tensor")
    };
    f(contiguous(cpu.as_slice::<T>()?, layout, what)?)
}

/// [`contiguous`] for an f32 storage.
fn f32s<'a>(s: &'a CpuStorage, layout: &Layout, what: &str) -> Result<&'a [f32]> {
    let CpuStorage::F32(data) = s else {
        candle_core::bail!("{what}: needs f32")
    };
    contiguous(data, layout, what)
}

/// `x [N, F] + b [F]`, row by row.
struct AddBias;

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "towline-add-bias"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, b) = (f32s(s1, l1, "add_bias x")?, f32s(s2, l2, "add_bias b")?);
        if b.is_empty() || x.len() % b.len() != 0 {
            candle_core::bail!("add_bias: {:?} + {:?}", l1.dims(), l2.dims())
        }
        let mut y = x.to_vec();
        for row in y.chunks_exact_mut(b.len()) {
            for (v, bv) in row.iter_mut().zip(b) {
                *v += bv;
            }
        }
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(&self, _x: &Tensor, b: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let mut db = vec![0f32; b.elem_count()];
        with_values(grad, "add_bias grad", |g: &[f32]| {
            for row in g.chunks_exact(db.len()) {
                for (d, gv) in db.iter_mut().zip(row) {
                    *d += gv;
                }
            }
            Ok(())
        })?;
        Ok((Some(grad.clone()), Some(Tensor::from_vec(db, b.dims(), b.device())?)))
    }
}

/// `x [N, F] + b [F]` (a contiguous `x`; any leading shape of N rows).
pub fn add_bias(x: &Tensor, b: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op2(b, AddBias)
}

/// `max(x + b, 0)`, row by row.
struct AddBiasRelu;

impl CustomOp2 for AddBiasRelu {
    fn name(&self) -> &'static str {
        "towline-add-bias-relu"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let (x, b) = (f32s(s1, l1, "add_bias_relu x")?, f32s(s2, l2, "add_bias_relu b")?);
        if b.is_empty() || x.len() % b.len() != 0 {
            candle_core::bail!("add_bias_relu: {:?} + {:?}", l1.dims(), l2.dims())
        }
        let mut y = Vec::with_capacity(x.len());
        for row in x.chunks_exact(b.len()) {
            y.extend(row.iter().zip(b).map(|(v, bv)| (v + bv).max(0.0)));
        }
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    /// Both gradients in one pass over the output and its gradient: the
    /// gradient where the output is positive, and its sum over rows.
    fn bwd(&self, x: &Tensor, b: &Tensor, res: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let mut db = vec![0f32; b.elem_count()];
        let mut dx = Vec::with_capacity(x.elem_count());
        with_values(res, "add_bias_relu output", |y: &[f32]| {
            with_values(grad, "add_bias_relu grad", |g: &[f32]| {
                for (ys, gs) in y.chunks_exact(db.len()).zip(g.chunks_exact(db.len())) {
                    for ((d, &yv), &gv) in db.iter_mut().zip(ys).zip(gs) {
                        let kept = if yv > 0.0 { gv } else { 0.0 };
                        dx.push(kept);
                        *d += kept;
                    }
                }
                Ok(())
            })
        })?;
        Ok((
            Some(Tensor::from_vec(dx, x.dims(), x.device())?),
            Some(Tensor::from_vec(db, b.dims(), b.device())?),
        ))
    }
}

/// `max(x + b, 0)` for `x [N, F]` and `b [F]` (a contiguous `x`): the same
/// values as a ReLU of [`add_bias`] and gradients up to summation order.
pub fn add_bias_relu(x: &Tensor, b: &Tensor) -> Result<Tensor> {
    x.contiguous()?.apply_op2(b, AddBiasRelu)
}

/// The shape of a convolution without padding over `[B, channels·size·size]`
/// channel-major inputs.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ConvGeometry {
    /// Input channels.
    pub channels: usize,
    /// Input side.
    pub size: usize,
    /// Kernel side.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
}

impl ConvGeometry {
    /// Output side.
    pub fn out(&self) -> usize {
        (self.size - self.kernel) / self.stride + 1
    }

    /// Output positions (out²).
    pub fn positions(&self) -> usize {
        self.out() * self.out()
    }

    /// Values in one patch (channels · kernel²).
    pub fn patch(&self) -> usize {
        self.channels * self.kernel * self.kernel
    }

    /// Input values per sample.
    pub fn cells(&self) -> usize {
        self.channels * self.size * self.size
    }

    /// For the `j`-th value of an [`Im2col`] patch (kernel row, kernel
    /// column, channel), the row of a weight laid out (channel, kernel row,
    /// kernel column) that multiplies it: the weights keep the layout of
    /// the checkpoints (and of the ONNX graph's `Conv` weights, transposed),
    /// and are read in this order by the layers that [`Im2col`] feeds.
    pub fn position_major_rows(&self) -> Vec<u32> {
        let (k, c) = (self.kernel, self.channels);
        let mut rows = Vec::with_capacity(self.patch());
        for ky in 0..k {
            for kx in 0..k {
                for ch in 0..c {
                    rows.push((ch * k * k + ky * k + kx) as u32);
                }
            }
        }
        rows
    }

    /// For each output position and each patch value (channel, kernel row,
    /// kernel column), the input value it reads from channel-major input:
    /// the gather form of the convolution, which the tests check the fast
    /// layers against.
    #[cfg(test)]
    pub fn gather_index(&self) -> Vec<u32> {
        let (s, k, st, out) = (self.size, self.kernel, self.stride, self.out());
        let mut idx = Vec::with_capacity(self.positions() * self.patch());
        for oy in 0..out {
            for ox in 0..out {
                for c in 0..self.channels {
                    for ky in 0..k {
                        for kx in 0..k {
                            idx.push((c * s * s + (oy * st + ky) * s + ox * st + kx) as u32);
                        }
                    }
                }
            }
        }
        idx
    }
}

/// The patches of a convolution over position-major input (each cell's
/// channels side by side, as the layers before it write them): `[B, S·S·C]`
/// → `[B·P, k·k·C]`, each row one output position's patch ordered (kernel
/// row, kernel column, channel), so a kernel row of every channel is one run
/// of `k·C` values in the input and in the patch alike.
#[derive(Clone, Copy, Debug)]
pub struct Im2col(pub ConvGeometry);

impl Im2col {
    /// Values in one run: a kernel row of every channel.
    fn run(&self) -> usize {
        self.0.kernel * self.0.channels
    }

    /// Calls `f(input offset, patch offset)` for every kernel row of every
    /// output position of one sample: a run of [`Self::run`] values.
    fn for_each_run(&self, mut f: impl FnMut(usize, usize)) {
        let ConvGeometry {
            channels: c,
            size: s,
            kernel: k,
            stride: st,
        } = self.0;
        let (out, patch) = (self.0.out(), self.0.patch());
        for oy in 0..out {
            for ox in 0..out {
                let pos = oy * out + ox;
                for ky in 0..k {
                    f(((oy * st + ky) * s + ox * st) * c, pos * patch + ky * k * c);
                }
            }
        }
    }

    /// Applies it to `x` `[B, S·S·C]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        x.contiguous()?.apply_op1(*self)
    }
}

impl CustomOp1 for Im2col {
    fn name(&self) -> &'static str {
        "towline-im2col"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = f32s(s, l, "im2col")?;
        let g = self.0;
        if x.len() % g.cells() != 0 {
            candle_core::bail!("im2col: {:?} does not fit {g:?}", l.dims())
        }
        let (b, rows, k) = (x.len() / g.cells(), g.positions() * g.patch(), self.run());
        // The runs come in patch order, so the columns are appended (no
        // zero-filled buffer to overwrite).
        let mut cols = Vec::with_capacity(b * rows);
        for xs in x.chunks_exact(g.cells()) {
            self.for_each_run(|from, _| cols.extend_from_slice(&xs[from..from + k]));
        }
        Ok((CpuStorage::F32(cols), Shape::from((b * g.positions(), g.patch()))))
    }

    fn bwd(&self, x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let g = self.0;
        let (rows, k) = (g.positions() * g.patch(), self.run());
        let mut dx = vec![0f32; x.elem_count()];
        with_values(grad, "im2col grad", |dy: &[f32]| {
            for (ds, gs) in dx.chunks_exact_mut(g.cells()).zip(dy.chunks_exact(rows)) {
                self.for_each_run(|from, to| {
                    for (d, gv) in ds[from..from + k].iter_mut().zip(&gs[to..to + k]) {
                        *d += gv;
                    }
                });
            }
            Ok(())
        })?;
        Ok(Some(Tensor::from_vec(dx, x.dims(), x.device())?))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .flatten_all()
            .unwrap()
            .max(0)
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    #[test]
    fn add_bias_equals_broadcast_add_in_value_and_both_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (37, 6), &dev)?)?;
        let b = Var::from_tensor(&Tensor::randn(0f32, 1.0, 6, &dev)?)?;
        let probe = Tensor::randn(0f32, 1.0, (37, 6), &dev)?;
        let ours = add_bias(x.as_tensor(), b.as_tensor())?;
        let reference = x.as_tensor().broadcast_add(b.as_tensor())?;
        assert_eq!(max_diff(&ours, &reference), 0.0);
        let go = (&ours * &probe)?.sum_all()?.backward()?;
        let gr = (&reference * &probe)?.sum_all()?.backward()?;
        for v in [&x, &b] {
            let (a, r) = (go.get(v.as_tensor()).unwrap(), gr.get(v.as_tensor()).unwrap());
            assert!(max_diff(a, r) < 1e-5, "{}", max_diff(a, r));
        }
        assert!(add_bias(x.as_tensor(), &Tensor::zeros(4, candle_core::DType::F32, &dev)?).is_err());
        Ok(())
    }

    #[test]
    fn add_bias_relu_equals_relu_of_add_bias_in_value_and_both_gradients() -> Result<()> {
        let dev = Device::Cpu;
        // Fixed inputs, so the share of outputs cut is the same on every run.
        let wave: Vec<f32> = (0..41 * 5).map(|k| (k as f32 * 1.7 + 0.3).sin() * 1.5).collect();
        let x = Var::from_tensor(&Tensor::from_vec(wave, (41, 5), &dev)?)?;
        let b = Var::from_tensor(&Tensor::new(&[-0.4f32, -0.2, 0.05, 0.2, 0.4], &dev)?)?;
        let probe = Tensor::randn(0f32, 1.0, (41, 5), &dev)?;
        let fused = add_bias_relu(x.as_tensor(), b.as_tensor())?;
        let reference = add_bias(x.as_tensor(), b.as_tensor())?.relu()?;
        assert_eq!(max_diff(&fused, &reference), 0.0);
        // 99 of the 205 outputs are cut: the gradients must differ from none.
        let cut = fused
            .eq(0f32)?
            .to_dtype(candle_core::DType::F32)?
            .sum_all()?
            .to_scalar::<f32>()?;
        assert_eq!(cut, 99.0, "{cut} of 205 cut");
        let gf = (&fused * &probe)?.sum_all()?.backward()?;
        let gr = (&reference * &probe)?.sum_all()?.backward()?;
        for v in [&x, &b] {
            let (a, r) = (gf.get(v.as_tensor()).unwrap(), gr.get(v.as_tensor()).unwrap());
            assert!(max_diff(a, r) < 1e-5, "{}", max_diff(a, r));
        }
        assert!(add_bias_relu(x.as_tensor(), &Tensor::zeros(3, candle_core::DType::F32, &dev)?).is_err());
        Ok(())
    }

    #[test]
    fn the_gather_index_reads_each_positions_patch_in_channel_row_column_order() {
        // One 4×4 channel, 2×2 kernels at stride 2: four positions, each
        // reading its 2×2 block row by row.
        let g = ConvGeometry {
            channels: 1,
            size: 4,
            kernel: 2,
            stride: 2,
        };
        assert_eq!(
            g.gather_index(),
            vec![0, 1, 4, 5, 2, 3, 6, 7, 8, 9, 12, 13, 10, 11, 14, 15]
        );
        // Two channels: the second channel's cells follow the first's.
        let g2 = ConvGeometry { channels: 2, ..g };
        assert_eq!(&g2.gather_index()[..8], &[0, 1, 4, 5, 16, 17, 20, 21]);
    }

    #[test]
    fn position_major_rows_name_each_patch_values_weight_row() {
        // Two channels, 2×2 kernels: patch (row, column, channel) → weight
        // row channel·4 + row·2 + column.
        let g = ConvGeometry {
            channels: 2,
            size: 4,
            kernel: 2,
            stride: 2,
        };
        assert_eq!(g.position_major_rows(), vec![0, 4, 1, 5, 2, 6, 3, 7]);
    }

    #[test]
    fn im2col_equals_the_gather_it_replaces_and_its_gradient_is_the_scatter() -> Result<()> {
        let dev = Device::Cpu;
        // The actor's second layer: 8 channels of 18², kernel 3, stride 2.
        let geometry = ConvGeometry {
            channels: 8,
            size: 18,
            kernel: 3,
            stride: 2,
        };
        let op = Im2col(geometry);
        let b = 3;
        // The gather for position-major input, patches in (row, column,
        // channel) order: cell (y, x) channel c at (y·18 + x)·8 + c.
        let mut gather = Vec::new();
        for oy in 0..8 {
            for ox in 0..8 {
                for ky in 0..3 {
                    for kx in 0..3 {
                        for c in 0..8 {
                            gather.push((((oy * 2 + ky) * 18 + ox * 2 + kx) * 8 + c) as u32);
                        }
                    }
                }
            }
        }
        let idx = Tensor::from_vec(gather, 64 * 72, &dev)?;
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (b, 18 * 18 * 8), &dev)?)?;
        let ours = op.forward(x.as_tensor())?;
        let reference = x.as_tensor().index_select(&idx, 1)?.reshape((b * 64, 72))?;
        assert_eq!(ours.dims(), &[b * 64, 72]);
        assert_eq!(max_diff(&ours, &reference), 0.0);
        let probe = Tensor::randn(0f32, 1.0, (b * 64, 72), &dev)?;
        let go = (&ours * &probe)?.sum_all()?.backward()?;
        let gr = (&reference * &probe)?.sum_all()?.backward()?;
        let (a, r) = (go.get(x.as_tensor()).unwrap(), gr.get(x.as_tensor()).unwrap());
        assert!(max_diff(a, r) < 1e-5, "{}", max_diff(a, r));
        Ok(())
    }
}
