//! The paper's networks in candle, written out so every part has a backward
//! pass: vector MLP 2×128 ReLU; grid CNN [kernel, filters, stride] = [5,8,3],
//! [3,16,2], [3,32,2], [3,64,2], ReLU, no padding (57×57 → 1×1), the first
//! layer as a scatter of the grids' set cells ([`SparseConv`]), the others as
//! im2col + matmul (candle's conv2d weight gradient is a performance cliff); concat →
//! one GRU layer (gate order r, z, n as PyTorch) with layer norm on its
//! output; then heads of 2×128 ReLU. The actor's heads give the Gaussian's
//! mean and std (std = 0.05 + 0.95·σ(x), bounded and smooth); the critic has hidden sizes doubled and
//! one value head. Orthogonal initialisation throughout.

use candle_core::{DType, Device, Result, Tensor, Var, D};
use rand::Rng;
use rand_distr::StandardNormal;

use towline_core::policy::ActionDistribution;
use towline_server::world::observe::{GRID_CHANNELS, GRID_SIZE};

use crate::ops::{add_bias, add_bias_relu, ConvGeometry, Im2col};
use crate::sparse_conv::SparseConv;

/// Layers of the grid CNN: (kernel, filters, stride).
pub const CNN_LAYERS: [(usize, usize, usize); 4] = [(5, 8, 3), (3, 16, 2), (3, 32, 2), (3, 64, 2)];
/// Layer-norm epsilon.
const LN_EPS: f64 = 1e-5;

/// Every trainable tensor of a network, by name (for the optimizer and
/// checkpoints).
#[derive(Default)]
pub struct Params {
    /// (name, variable), in creation order.
    pub vars: Vec<(String, Var)>,
}

impl Params {
    /// Sets every variable from `tensors[prefix + name]` (a checkpoint's).
    /// The error names the first missing tensor.
    pub fn restore(
        &self,
        tensors: &std::collections::HashMap<String, Tensor>,
        prefix: &str,
    ) -> std::result::Result<(), String> {
        for (name, var) in &self.vars {
            let key = format!("{prefix}{name}");
            let saved = tensors.get(&key).ok_or_else(|| format!("missing tensor {key}"))?;
            var.set(saved).map_err(|e| format!("{key}: {e}"))?;
        }
        Ok(())
    }

    /// Copies every variable's values from `other`, a network of the same
    /// shape. The error names the first parameter that does not match.
    pub fn copy_from(&self, other: &Params) -> std::result::Result<(), String> {
        if self.vars.len() != other.vars.len() {
            return Err(format!("{} parameters, not {}", other.vars.len(), self.vars.len()));
        }
        for ((n1, v1), (n2, v2)) in self.vars.iter().zip(&other.vars) {
            if n1 != n2 {
                return Err(format!("parameter {n2} does not match {n1}"));
            }
            v1.set(v2.as_tensor()).map_err(|e| format!("{n1}: {e}"))?;
        }
        Ok(())
    }

    fn add(&mut self, name: String, data: Vec<f32>, shape: &[usize], dev: &Device) -> Result<Tensor> {
        let var = Var::from_tensor(&Tensor::from_vec(data, shape, dev)?)?;
        let t = var.as_tensor().clone();
        self.vars.push((name, var));
        Ok(t)
    }
}

/// An orthogonal `rows × cols` matrix times `gain` (Gram–Schmidt on a
/// Gaussian matrix, along the longer side).
pub fn orthogonal(rows: usize, cols: usize, gain: f32, rng: &mut impl Rng) -> Vec<f32> {
    let (n, m) = if rows >= cols { (rows, cols) } else { (cols, rows) };
    // m orthonormal vectors of length n.
    let mut q: Vec<Vec<f32>> = Vec::with_capacity(m);
    while q.len() < m {
        let mut v: Vec<f32> = (0..n).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
        for u in &q {
            let d: f32 = v.iter().zip(u).map(|(a, b)| a * b).sum();
            v.iter_mut().zip(u).for_each(|(a, b)| *a -= d * b);
        }
        let norm = v.iter().map(|a| a * a).sum::<f32>().sqrt();
        if norm > 1e-6 {
            q.push(v.into_iter().map(|a| a / norm).collect());
        }
    }
    let mut out = vec![0.0; rows * cols];
    for r in 0..rows {
        for c in 0..cols {
            out[r * cols + c] = gain * if rows >= cols { q[c][r] } else { q[r][c] };
        }
    }
    out
}

/// y = x·W + b with W `[in, out]`.
pub struct Linear {
    /// Weight `[in, out]`.
    pub w: Tensor,
    /// Bias `[out]`.
    pub b: Tensor,
}

impl Linear {
    fn new(
        p: &mut Params,
        name: &str,
        inp: usize,
        out: usize,
        gain: f32,
        rng: &mut impl Rng,
        dev: &Device,
    ) -> Result<Self> {
        Ok(Self {
            w: p.add(format!("{name}.w"), orthogonal(inp, out, gain, rng), &[inp, out], dev)?,
            b: p.add(format!("{name}.b"), vec![0.0; out], &[out], dev)?,
        })
    }

    /// Applies the layer to `[B, in]`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        add_bias(&x.matmul(&self.w)?, &self.b)
    }

    /// Applies the layer and a ReLU to `[B, in]`.
    pub fn forward_relu(&self, x: &Tensor) -> Result<Tensor> {
        add_bias_relu(&x.matmul(&self.w)?, &self.b)
    }
}

/// A convolution as im2col and a matmul, ReLU after.
pub struct Conv {
    /// Weight `[channels·k·k, filters]`, rows in (channel, kernel row,
    /// kernel column) order.
    pub w: Tensor,
    /// Bias `[filters]`.
    pub b: Tensor,
    /// The weight rows in the order of an [`Im2col`] patch
    /// ([`ConvGeometry::position_major_rows`]).
    patch_rows: Tensor,
    /// Its shape.
    pub geometry: ConvGeometry,
    /// Filters.
    pub filters: usize,
}

impl Conv {
    fn new(
        p: &mut Params,
        name: &str,
        geometry: ConvGeometry,
        filters: usize,
        rng: &mut impl Rng,
        dev: &Device,
    ) -> Result<Self> {
        let patch = geometry.patch();
        Ok(Self {
            w: p.add(
                format!("{name}.w"),
                orthogonal(patch, filters, 2f32.sqrt(), rng),
                &[patch, filters],
                dev,
            )?,
            b: p.add(format!("{name}.b"), vec![0.0; filters], &[filters], dev)?,
            patch_rows: Tensor::from_vec(geometry.position_major_rows(), patch, dev)?,
            geometry,
            filters,
        })
    }

    /// `[B, size·size·channels]` → `[B, out·out·filters]`, both
    /// position-major (each position's channels side by side), so no layer
    /// transposes its output for the next; the weight keeps its (channel,
    /// kernel row, kernel column) rows and is read in the patches' order.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, p) = (x.dim(0)?, self.geometry.positions());
        let cols = Im2col(self.geometry).forward(x)?;
        let w = self.w.index_select(&self.patch_rows, 0)?;
        add_bias_relu(&cols.matmul(&w)?, &self.b)?.reshape((b, p * self.filters))
    }

    /// As a first layer: `[B, channels·size·size]` u8 grids →
    /// `[B, filters·out·out]`, by scattering the set cells ([`SparseConv`],
    /// which applies the ReLU itself).
    fn forward_grids(&self, grids: &Tensor) -> Result<Tensor> {
        let sparse = SparseConv {
            geometry: self.geometry,
            filters: self.filters,
        };
        sparse.forward(grids, &self.w, &self.b)
    }
}

/// A GRU cell (PyTorch layout and gate order r, z, n).
pub struct Gru {
    w_i: Tensor,
    w_h: Tensor,
    b_i: Tensor,
    b_h: Tensor,
    hidden: usize,
}

impl Gru {
    fn new(p: &mut Params, name: &str, inp: usize, hidden: usize, rng: &mut impl Rng, dev: &Device) -> Result<Self> {
        let mut w_i = Vec::with_capacity(inp * 3 * hidden);
        let mut w_h = Vec::with_capacity(hidden * 3 * hidden);
        let gi: Vec<Vec<f32>> = (0..3).map(|_| orthogonal(inp, hidden, 1.0, rng)).collect();
        let gh: Vec<Vec<f32>> = (0..3).map(|_| orthogonal(hidden, hidden, 1.0, rng)).collect();
        for r in 0..inp {
            for g in &gi {
                w_i.extend_from_slice(&g[r * hidden..(r + 1) * hidden]);
            }
        }
        for r in 0..hidden {
            for g in &gh {
                w_h.extend_from_slice(&g[r * hidden..(r + 1) * hidden]);
            }
        }
        Ok(Self {
            w_i: p.add(format!("{name}.w_i"), w_i, &[inp, 3 * hidden], dev)?,
            w_h: p.add(format!("{name}.w_h"), w_h, &[hidden, 3 * hidden], dev)?,
            b_i: p.add(format!("{name}.b_i"), vec![0.0; 3 * hidden], &[3 * hidden], dev)?,
            b_h: p.add(format!("{name}.b_h"), vec![0.0; 3 * hidden], &[3 * hidden], dev)?,
            hidden,
        })
    }

    /// One step: input `[B, in]`, state `[B, hidden]` → next state.
    fn step(&self, x: &Tensor, h: &Tensor) -> Result<Tensor> {
        let n = self.hidden;
        let gi = add_bias(&x.matmul(&self.w_i)?, &self.b_i)?;
        let gh = add_bias(&h.matmul(&self.w_h)?, &self.b_h)?;
        let r = candle_nn::ops::sigmoid(&(gi.narrow(1, 0, n)? + gh.narrow(1, 0, n)?)?)?;
        let z = candle_nn::ops::sigmoid(&(gi.narrow(1, n, n)? + gh.narrow(1, n, n)?)?)?;
        let c = (gi.narrow(1, 2 * n, n)? + (r * gh.narrow(1, 2 * n, n)?)?)?.tanh()?;
        // h' = (1 − z)·n + z·h = n + z·(h − n)
        &c + (z * (h - &c)?)?
    }
}

/// Layer norm over the last dimension, written out (candle's fused layer
/// norm has no backward).
pub struct LayerNorm {
    g: Tensor,
    b: Tensor,
}

impl LayerNorm {
    fn new(p: &mut Params, name: &str, dim: usize, dev: &Device) -> Result<Self> {
        Ok(Self {
            g: p.add(format!("{name}.g"), vec![1.0; dim], &[dim], dev)?,
            b: p.add(format!("{name}.b"), vec![0.0; dim], &[dim], dev)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        centred
            .broadcast_div(&(var + LN_EPS)?.sqrt()?)?
            .broadcast_mul(&self.g)?
            .broadcast_add(&self.b)
    }
}

/// A head: two hidden ReLU layers and a linear output.
pub struct Head {
    l1: Linear,
    l2: Linear,
    out: Linear,
}

impl Head {
    #[allow(clippy::too_many_arguments)]
    fn new(
        p: &mut Params,
        name: &str,
        inp: usize,
        hidden: usize,
        out: usize,
        gain: f32,
        rng: &mut impl Rng,
        dev: &Device,
    ) -> Result<Self> {
        Ok(Self {
            l1: Linear::new(p, &format!("{name}.l1"), inp, hidden, 2f32.sqrt(), rng, dev)?,
            l2: Linear::new(p, &format!("{name}.l2"), hidden, hidden, 2f32.sqrt(), rng, dev)?,
            out: Linear::new(p, &format!("{name}.out"), hidden, out, gain, rng, dev)?,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.out.forward(&self.l2.forward_relu(&self.l1.forward_relu(x)?)?)
    }
}

/// The shape of one tower (actor or critic).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TowerShape {
    /// Vector input size.
    pub vector: usize,
    /// Grid channels (3 for the actor, 3·n for the critic of n robots).
    pub channels: usize,
    /// Hidden width (128 actor, 256 critic).
    pub hidden: usize,
}

/// MLP + CNN → GRU + layer norm: the shared body of actor and critic.
pub struct Body {
    mlp1: Linear,
    mlp2: Linear,
    convs: Vec<Conv>,
    gru: Gru,
    norm: LayerNorm,
    /// Its shape.
    pub shape: TowerShape,
}

impl Body {
    fn new(p: &mut Params, name: &str, shape: TowerShape, rng: &mut impl Rng, dev: &Device) -> Result<Self> {
        let h = shape.hidden;
        let mlp1 = Linear::new(p, &format!("{name}.mlp1"), shape.vector, h, 2f32.sqrt(), rng, dev)?;
        let mlp2 = Linear::new(p, &format!("{name}.mlp2"), h, h, 2f32.sqrt(), rng, dev)?;
        let mut convs = Vec::new();
        let (mut c, mut s) = (shape.channels, GRID_SIZE);
        // The critic's CNN doubles the filters too.
        let scale = h / 128;
        for (k, (kernel, filters, stride)) in CNN_LAYERS.iter().enumerate() {
            let geometry = ConvGeometry {
                channels: c,
                size: s,
                kernel: *kernel,
                stride: *stride,
            };
            convs.push(Conv::new(
                p,
                &format!("{name}.conv{k}"),
                geometry,
                filters * scale,
                rng,
                dev,
            )?);
            c = filters * scale;
            s = geometry.out();
        }
        let cnn_out = c * s * s;
        let gru = Gru::new(p, &format!("{name}.gru"), h + cnn_out, h, rng, dev)?;
        let norm = LayerNorm::new(p, &format!("{name}.norm"), h, dev)?;
        Ok(Self {
            mlp1,
            mlp2,
            convs,
            gru,
            norm,
            shape,
        })
    }

    /// The feed-forward part: vector `[B, V]`, grids `[B, C·57·57]` (u8
    /// cells, 0/1) → the GRU's input `[B, H + CNN out]`.
    pub fn encode(&self, vector: &Tensor, grids: &Tensor) -> Result<Tensor> {
        let v = self.mlp2.forward_relu(&self.mlp1.forward_relu(vector)?)?;
        let (first, rest) = self
            .convs
            .split_first()
            .ok_or_else(|| candle_core::Error::Msg("a CNN without layers".into()))?;
        let mut g = first.forward_grids(grids)?;
        for c in rest {
            g = c.forward(&g)?;
        }
        Tensor::cat(&[&v, &g], 1)
    }

    /// One step: vector `[B, V]`, grids `[B, C·57·57]` (u8 cells, 0/1), state
    /// `[B, H]` → (features `[B, H]`, next state `[B, H]`).
    pub fn step(&self, vector: &Tensor, grids: &Tensor, h: &Tensor) -> Result<(Tensor, Tensor)> {
        let next = self.gru.step(&self.encode(vector, grids)?, h)?;
        Ok((self.norm.forward(&next)?, next))
    }

    /// `keeps.len()` steps at once, as in training's recurrent chunks:
    /// inputs step-major (`[T·B, V]`, `[T·B, C·57·57]`), state `h0` `[B, H]`,
    /// and before step t the state is multiplied by `keeps[t]` `[B, 1]` (0
    /// where an episode starts). Each step encodes its own rows of the
    /// inputs (slicing an input costs nothing; slicing one encoding of all
    /// T·B rows would cost every step's backward pass a zero-padded copy of
    /// the whole gradient), the layer norm runs once over all rows, so the
    /// result equals T calls of [`Body::step`]. → features `[T·B, H]`.
    pub fn sequence(&self, vector: &Tensor, grids: &Tensor, h0: &Tensor, keeps: &[Tensor]) -> Result<Tensor> {
        let b = h0.dim(0)?;
        let mut h = h0.clone();
        let mut states = Vec::with_capacity(keeps.len());
        for (t, keep) in keeps.iter().enumerate() {
            let x = self.encode(&vector.narrow(0, t * b, b)?, &grids.narrow(0, t * b, b)?)?;
            h = self.gru.step(&x, &h.broadcast_mul(keep)?)?;
            states.push(h.clone());
        }
        self.norm.forward(&Tensor::cat(&states, 0)?)
    }
}

/// Lowest standard deviation of the action distribution (the paper's lower
/// bound).
pub const STD_MIN: f64 = 0.05;
/// Highest standard deviation (ours): actions are in units of the robot's
/// limits and clipped to them, so a wider Gaussian only adds noise while the
/// entropy bonus keeps rewarding it (a first run's std grew to ~3 in 60 k
/// steps). Both bounds are a sigmoid's, not a clip: under a clip, a std
/// pushed past the bound by the entropy bonus gets no gradient back (the
/// stage-1 actor after 1.28 M steps sat at exactly 1.0 for most inputs,
/// its exploration stuck at the widest). 1.0, the bound the committed
/// stage-1 checkpoint was trained with: 0.5 (the reference
/// MAPPO's `std_y_coef`; at 1.0 a third of each dimension's samples fall
/// outside the limits), and every run resumed from that checkpoint with
/// 0.5 lost success on 1,024 maps instead of gaining (40.0 % → 39.2 % and
/// 37.0 %; → 37.5 % at 1.77 M and 35.4 % at 2.11 M).
pub const STD_MAX: f64 = 1.0;

/// One convolution's tensors, for export.
pub struct ConvParts<'a> {
    /// Its shape (channels, kernel, stride, positions).
    pub geometry: ConvGeometry,
    /// Weight `[patch, filters]`.
    pub w: &'a Tensor,
    /// Bias.
    pub b: &'a Tensor,
    /// Filters.
    pub filters: usize,
}

/// Every tensor of the actor, in forward order, for the ONNX exporter.
pub struct ExportParts<'a> {
    /// Vector MLP layer 1 (w, b).
    pub mlp1: (&'a Tensor, &'a Tensor),
    /// Vector MLP layer 2.
    pub mlp2: (&'a Tensor, &'a Tensor),
    /// CNN layers.
    pub convs: Vec<ConvParts<'a>>,
    /// GRU (w_i, w_h, b_i, b_h).
    pub gru: (&'a Tensor, &'a Tensor, &'a Tensor, &'a Tensor),
    /// Layer norm (g, b).
    pub norm: (&'a Tensor, &'a Tensor),
    /// Mean head: l1, l2, out.
    pub mean: [(&'a Tensor, &'a Tensor); 3],
    /// Std head: l1, l2, out.
    pub std: [(&'a Tensor, &'a Tensor); 3],
}

/// The shared decentralized actor.
pub struct Actor {
    /// Body.
    pub body: Body,
    mean: Head,
    std: Head,
    /// Parameters.
    pub params: Params,
    /// How its Gaussian becomes commands.
    pub distribution: ActionDistribution,
}

impl Actor {
    /// A fresh actor (vector 10, grids 3 × 57 × 57, hidden 128, action 3).
    pub fn new(rng: &mut impl Rng, dev: &Device) -> Result<Self> {
        let mut p = Params::default();
        let shape = TowerShape {
            vector: towline_server::world::observe::VECTOR_DIM,
            channels: GRID_CHANNELS,
            hidden: 128,
        };
        let body = Body::new(&mut p, "actor", shape, rng, dev)?;
        let mean = Head::new(&mut p, "actor.mean", 128, 128, 3, 0.01, rng, dev)?;
        let std = Head::new(&mut p, "actor.std", 128, 128, 3, 0.01, rng, dev)?;
        Ok(Self {
            body,
            mean,
            std,
            params: p,
            distribution: ActionDistribution::Clipped,
        })
    }

    /// The tensors in forward order, for export.
    pub fn export_parts(&self) -> ExportParts<'_> {
        let b = &self.body;
        fn head(h: &Head) -> [(&Tensor, &Tensor); 3] {
            [(&h.l1.w, &h.l1.b), (&h.l2.w, &h.l2.b), (&h.out.w, &h.out.b)]
        }
        ExportParts {
            mlp1: (&b.mlp1.w, &b.mlp1.b),
            mlp2: (&b.mlp2.w, &b.mlp2.b),
            convs: b
                .convs
                .iter()
                .map(|c| ConvParts {
                    geometry: c.geometry,
                    w: &c.w,
                    b: &c.b,
                    filters: c.filters,
                })
                .collect(),
            gru: (&b.gru.w_i, &b.gru.w_h, &b.gru.b_i, &b.gru.b_h),
            norm: (&b.norm.g, &b.norm.b),
            mean: head(&self.mean),
            std: head(&self.std),
        }
    }

    /// One step → (mean `[B, 3]`, std `[B, 3]`, next state `[B, 128]`).
    /// Actions are in units of the robot's limits (−1..1 maps to them).
    pub fn step(&self, vector: &Tensor, grids: &Tensor, h: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
        let (f, next) = self.body.step(vector, grids, h)?;
        let (mean, std) = self.heads(&f)?;
        Ok((mean, std, next))
    }

    /// A recurrent chunk at once (see [`Body::sequence`]) → (mean, std),
    /// each `[T·B, 3]`, step-major.
    pub fn sequence(&self, vector: &Tensor, grids: &Tensor, h0: &Tensor, keeps: &[Tensor]) -> Result<(Tensor, Tensor)> {
        self.heads(&self.body.sequence(vector, grids, h0, keeps)?)
    }

    /// Features → (mean, std): std = STD_MIN + (STD_MAX − STD_MIN)·σ(raw),
    /// bounded and smooth, so the policy gradient can always move it.
    fn heads(&self, f: &Tensor) -> Result<(Tensor, Tensor)> {
        let raw = self.std.forward(f)?;
        let std = candle_nn::ops::sigmoid(&raw)?.affine(STD_MAX - STD_MIN, STD_MIN)?;
        Ok((self.mean.forward(f)?, std))
    }
}

/// A centralized critic for one team size.
pub struct Critic {
    /// Body.
    pub body: Body,
    value: Head,
    /// Parameters.
    pub params: Params,
}

impl Critic {
    /// A fresh critic for `robots` robots (hidden 256).
    pub fn new(robots: usize, rng: &mut impl Rng, dev: &Device) -> Result<Self> {
        let mut p = Params::default();
        let vector = robots * towline_server::world::observe::VECTOR_DIM
            + towline_server::world::randomize::privileged_len(robots);
        let shape = TowerShape {
            vector,
            channels: GRID_CHANNELS * robots,
            hidden: 256,
        };
        let body = Body::new(&mut p, &format!("critic{robots}"), shape, rng, dev)?;
        let value = Head::new(&mut p, &format!("critic{robots}.value"), 256, 256, 1, 1.0, rng, dev)?;
        Ok(Self { body, value, params: p })
    }

    /// One step → (value `[B]`, next state `[B, 256]`).
    pub fn step(&self, vector: &Tensor, grids: &Tensor, h: &Tensor) -> Result<(Tensor, Tensor)> {
        let (f, next) = self.body.step(vector, grids, h)?;
        Ok((self.value.forward(&f)?.squeeze(1)?, next))
    }

    /// A recurrent chunk at once (see [`Body::sequence`]) → values `[T·B]`,
    /// step-major.
    pub fn sequence(&self, vector: &Tensor, grids: &Tensor, h0: &Tensor, keeps: &[Tensor]) -> Result<Tensor> {
        self.value
            .forward(&self.body.sequence(vector, grids, h0, keeps)?)?
            .squeeze(1)
    }
}

/// Log-density of `x` under a diagonal Gaussian, summed over the last dim.
pub fn gaussian_log_prob(x: &Tensor, mean: &Tensor, std: &Tensor) -> Result<Tensor> {
    gaussian_log_density(x, mean, std)?.sum(D::Minus1)
}

/// Log-density of `x` under a diagonal Gaussian, per dimension.
fn gaussian_log_density(x: &Tensor, mean: &Tensor, std: &Tensor) -> Result<Tensor> {
    let z = ((x - mean)? / std)?;
    let log2pi = (2.0 * std::f64::consts::PI).ln();
    ((z.sqr()? * -0.5)? - std.log()?)?.affine(1.0, -0.5 * log2pi)
}

/// Log-probability of the action `low + (high − low)·(tanh(u) + 1)/2` that
/// the pre-action sample `u` becomes under a tanh-squashed diagonal
/// Gaussian (`towline_core::policy::ActionDistribution::TanhSquashed`):
/// the Gaussian's log-density of `u` less the log-determinant of the
/// squash, Σ log((high − low)/2 · (1 − tanh²(u))), taken in its stable form
/// log(1 − tanh²(u)) = 2·(ln 2 − u − softplus(−2u)). Summed over the last
/// dim. The log-determinant does not depend on the actor's weights, so
/// PPO's ratios and gradients are those of the Gaussian over `u`.
pub fn squashed_gaussian_log_prob(
    u: &Tensor,
    mean: &Tensor,
    std: &Tensor,
    low: &[f32],
    high: &[f32],
) -> Result<Tensor> {
    (gaussian_log_density(u, mean, std)? - squash_log_det(u, low, high)?)?.sum(D::Minus1)
}

/// The squash's log-determinant per dimension at pre-action values `u`,
/// log((high − low)/2 · (1 − tanh²(u))), in the stable form
/// log(1 − tanh²(u)) = 2·(ln 2 − u − softplus(−2u)).
fn squash_log_det(u: &Tensor, low: &[f32], high: &[f32]) -> Result<Tensor> {
    let half_width: Vec<f32> = low.iter().zip(high).map(|(l, h)| ((h - l) * 0.5).ln()).collect();
    let log_half_width = Tensor::new(half_width.as_slice(), u.device())?.broadcast_as(u.shape())?;
    let minus_2u = u.affine(-2.0, 0.0)?;
    // softplus(x) = max(x, 0) + ln(1 + e^(−|x|)).
    let softplus = (minus_2u.relu()? + minus_2u.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?)?;
    let log_one_minus_tanh2 = (u + softplus)?.affine(-2.0, 2.0 * std::f64::consts::LN_2)?;
    log_one_minus_tanh2 + log_half_width
}

/// Entropy of the commands a tanh-squashed Gaussian executes, one
/// estimate per row of pre-action samples `u` (summed over the last dim):
/// the Gaussian's entropy plus the squash's log-determinant at the sample,
/// H(a) = H(u) + E[log |det ∂a/∂u|]. The sample is reparameterized as
/// `mean + std·ε` with ε = (u − mean)/std held fixed, so the estimate's
/// gradient reaches the mean and the std: a mean pushed into the squash's
/// flat tails, or a std that spreads the samples into them, loses entropy,
/// where the Gaussian's entropy alone pays for any spread in `u`. Averaged
/// over samples from the policy itself it is −E[log π(a)].
pub fn squashed_entropy(u: &Tensor, mean: &Tensor, std: &Tensor, low: &[f32], high: &[f32]) -> Result<Tensor> {
    let eps = ((u - mean)? / std)?.detach();
    let resampled = (mean + (std * eps)?)?;
    gaussian_entropy(std)? + squash_log_det(&resampled, low, high)?.sum(D::Minus1)?
}

/// Log-probability of the command `x` really sent under a diagonal Gaussian
/// whose samples are clipped to `[low, high]` per dimension (Fujita & Maeda
/// 2018, "Clipped Action Policy Gradient"): a sample at or beyond a limit
/// counts with the probability mass of its whole tail, log Φ((low − μ)/σ) or
/// log(1 − Φ((high − μ)/σ)), a sample inside with its density. A dimension
/// whose mean lies far beyond a limit then has a log-probability near 0
/// whatever its sample, so it adds neither noise to the policy gradient
/// nor to the ratio, where the plain density moves with every sample the
/// robot never sees. Summed over the last dim; tail masses are floored at
/// 1e-30 (log −69) to stay finite.
pub fn clipped_gaussian_log_prob(x: &Tensor, mean: &Tensor, std: &Tensor, low: &[f32], high: &[f32]) -> Result<Tensor> {
    // [n] broadcasts over the leading (batch) dims.
    let limit = |v: &[f32]| Tensor::new(v, x.device())?.broadcast_as(x.shape());
    let (low, high) = (limit(low)?, limit(high)?);
    let density = gaussian_log_density(x, mean, std)?;
    let tail_floor = 1e-30;
    let inv_sqrt2 = std::f64::consts::FRAC_1_SQRT_2;
    // Φ(u) = ½(1 + erf(u/√2)).
    let below = ((&low - mean)? / std)?
        .affine(inv_sqrt2, 0.0)?
        .erf()?
        .affine(0.5, 0.5)?
        .clamp(tail_floor, 1.0)?
        .log()?;
    let above = ((&high - mean)? / std)?
        .affine(inv_sqrt2, 0.0)?
        .erf()?
        .affine(-0.5, 0.5)?
        .clamp(tail_floor, 1.0)?
        .log()?;
    let at_low = x.le(&low)?;
    let at_high = x.ge(&high)?;
    at_low
        .where_cond(&below, &at_high.where_cond(&above, &density)?)?
        .sum(D::Minus1)
}

/// KL(p ‖ q) of diagonal Gaussians p = (mp, sp), q = (mq, sq), summed over
/// the last dim: Σ log(sq/sp) + (sp² + (mp − mq)²) / (2 sq²) − ½.
pub fn gaussian_kl(mp: &Tensor, sp: &Tensor, mq: &Tensor, sq: &Tensor) -> Result<Tensor> {
    let log_ratio = (sq.log()? - sp.log()?)?;
    let num = (sp.sqr()? + (mp - mq)?.sqr()?)?;
    let frac = (num / (sq.sqr()? * 2.0)?)?;
    (log_ratio + frac)?.affine(1.0, -0.5)?.sum(D::Minus1)
}

/// Entropy of a diagonal Gaussian, summed over the last dim.
pub fn gaussian_entropy(std: &Tensor) -> Result<Tensor> {
    let c = 0.5 + 0.5 * (2.0 * std::f64::consts::PI).ln();
    std.log()?.affine(1.0, c)?.sum(D::Minus1)
}

/// Zeros of `[b, n]` in f32.
pub fn zeros(b: usize, n: usize, dev: &Device) -> Result<Tensor> {
    Tensor::zeros((b, n), DType::F32, dev)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn orthogonal_columns_are_orthonormal() {
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(1);
        let m = orthogonal(6, 3, 1.0, &mut rng);
        for a in 0..3 {
            for b in 0..3 {
                let d: f32 = (0..6).map(|r| m[r * 3 + a] * m[r * 3 + b]).sum();
                assert!((d - if a == b { 1.0 } else { 0.0 }).abs() < 1e-5, "{a},{b}: {d}");
            }
        }
    }

    #[test]
    fn actor_and_critic_shapes_and_gradients() -> Result<()> {
        let dev = Device::Cpu;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(2);
        let actor = Actor::new(&mut rng, &dev)?;
        let b = 5;
        let v = Tensor::randn(0f32, 1.0, (b, 10), &dev)?;
        let g = Tensor::randn(0f32, 1.0, (b, 3 * 57 * 57), &dev)?.ge(0.8)?;
        let h = zeros(b, 128, &dev)?;
        let (mean, std, next) = actor.step(&v, &g, &h)?;
        assert_eq!(mean.dims(), &[b, 3]);
        assert_eq!(next.dims(), &[b, 128]);
        let min = std.flatten_all()?.min(0)?.to_scalar::<f32>()?;
        let max = std.flatten_all()?.max(0)?.to_scalar::<f32>()?;
        assert!(
            min >= STD_MIN as f32 - 1e-6 && max <= STD_MAX as f32 + 1e-6,
            "std in [{min}, {max}]"
        );
        // Every parameter gets a gradient (nothing silently detached).
        let loss = (mean.sqr()?.sum_all()? + std.sum_all()? + next.sum_all()?)?;
        let grads = loss.backward()?;
        for (name, var) in &actor.params.vars {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("no gradient for {name}"));
            assert!(g.sqr()?.sum_all()?.to_scalar::<f32>()?.is_finite());
        }
        let critic = Critic::new(2, &mut rng, &dev)?;
        let cv = Tensor::randn(0f32, 1.0, (b, 2 * 10 + 4 + 10), &dev)?;
        let cg = Tensor::zeros((b, 6 * 57 * 57), DType::U8, &dev)?;
        let (value, ch) = critic.step(&cv, &cg, &zeros(b, 256, &dev)?)?;
        assert_eq!(value.dims(), &[b]);
        assert_eq!(ch.dims(), &[b, 256]);
        Ok(())
    }

    #[test]
    fn a_sequence_equals_step_by_step_with_resets() -> Result<()> {
        let dev = Device::Cpu;
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let actor = Actor::new(&mut rng, &dev)?;
        let critic = Critic::new(1, &mut rng, &dev)?;
        let (t_len, b) = (4, 3);
        let v = Tensor::randn(0f32, 1.0, (t_len * b, 10), &dev)?;
        let g = Tensor::randn(0f32, 1.0, (t_len * b, 3 * 57 * 57), &dev)?.ge(0.7)?;
        let ah0 = Tensor::randn(0f32, 1.0, (b, 128), &dev)?;
        let ch0 = Tensor::randn(0f32, 1.0, (b, 256), &dev)?;
        let cv = Tensor::randn(0f32, 1.0, (t_len * b, critic.body.shape.vector), &dev)?;
        // Episode 1 restarts before step 2.
        let keeps: Vec<Tensor> = (0..t_len)
            .map(|t| Tensor::new(&[[1f32], [if t == 2 { 0.0 } else { 1.0 }], [1.0]], &dev))
            .collect::<Result<_>>()?;
        let (mean, std) = actor.sequence(&v, &g, &ah0, &keeps)?;
        let value = critic.sequence(&cv, &g, &ch0, &keeps)?;
        let (mut ah, mut ch) = (ah0, ch0);
        for (t, keep) in keeps.iter().enumerate() {
            let rows = |x: &Tensor| x.narrow(0, t * b, b);
            let (m, s, next) = actor.step(&rows(&v)?, &rows(&g)?, &ah.broadcast_mul(keep)?)?;
            let (val, cnext) = critic.step(&rows(&cv)?, &rows(&g)?, &ch.broadcast_mul(keep)?)?;
            for (seq, one) in [(rows(&mean)?, m), (rows(&std)?, s), (rows(&value)?, val)] {
                let diff = (seq - one)?.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>()?;
                assert!(diff < 1e-5, "step {t}: {diff}");
            }
            (ah, ch) = (next, cnext);
        }
        Ok(())
    }

    #[test]
    fn gaussian_kl_is_zero_for_equal_and_matches_the_formula() -> Result<()> {
        let dev = Device::Cpu;
        let m = Tensor::new(&[[0.3f32, -0.2, 0.0]], &dev)?;
        let s = Tensor::new(&[[0.5f32, 1.0, 2.0]], &dev)?;
        assert!(gaussian_kl(&m, &s, &m, &s)?.to_vec1::<f32>()?[0].abs() < 1e-6);
        let m2 = Tensor::new(&[[1.3f32, -0.2, 0.0]], &dev)?;
        let s2 = Tensor::new(&[[1.0f32, 1.0, 2.0]], &dev)?;
        // Only the first component differs: log(1/0.5) + (0.25 + 1) / 2 − 0.5
        let expect = 2f32.ln() + 1.25 / 2.0 - 0.5;
        let kl = gaussian_kl(&m, &s, &m2, &s2)?.to_vec1::<f32>()?[0];
        assert!((kl - expect).abs() < 1e-5, "{kl} vs {expect}");
        Ok(())
    }

    #[test]
    fn squashed_log_prob_is_the_density_of_the_executed_commands() -> Result<()> {
        // The forward component: limits [−0.5, 1], a Gaussian over u that
        // pushes most of its mass towards the upper limit.
        let dev = Device::Cpu;
        let (mean, std, low, high) = (0.8f32, 0.7f32, [-0.5f32], [1.0f32]);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(3);
        let squash = ActionDistribution::TanhSquashed;
        let n = 400_000;
        let bins = 30;
        let width = (high[0] - low[0]) / bins as f32;
        let mut counts = vec![0usize; bins];
        for _ in 0..n {
            let e: f32 = rng.sample(StandardNormal);
            let a = squash.action(&[mean + std * e, 0.0, 0.0])[0];
            counts[(((a - low[0]) / width) as usize).min(bins - 1)] += 1;
        }
        let mut mass = 0.0;
        let t = |v: f32| Tensor::new(&[[v]], &dev);
        let density_at = |a: f32| -> Result<f32> {
            // The pre-action value whose command is `a`.
            let u = (2.0 * (a - low[0]) / (high[0] - low[0]) - 1.0).atanh();
            Ok(squashed_gaussian_log_prob(&t(u)?, &t(mean)?, &t(std)?, &low, &high)?.to_vec1::<f32>()?[0].exp())
        };
        for (b, &count) in counts.iter().enumerate() {
            // The bin's mean density, from 16 points across it.
            let sub = 16;
            let mut density = 0.0;
            for j in 0..sub {
                density += density_at(low[0] + width * (b as f32 + (j as f32 + 0.5) / sub as f32))? / sub as f32;
            }
            let empirical = count as f32 / (n as f32 * width);
            mass += density * width;
            if empirical > 0.2 {
                assert!(
                    (density / empirical - 1.0).abs() < 0.03,
                    "bin {b}: density {density} vs {empirical}"
                );
            }
        }
        assert!((mass - 1.0).abs() < 0.03, "the density integrates to {mass}");
        Ok(())
    }

    #[test]
    fn squashed_entropy_is_the_executed_commands_entropy_and_pulls_out_of_the_tails() -> Result<()> {
        let dev = Device::Cpu;
        let (low, high) = ([-0.5f32], [1.0f32]);
        let mut rng = rand_pcg::Pcg64Mcg::seed_from_u64(5);
        let n = 200_000;
        // (entropy estimate, −E[log π(a)], d/dmean, d/dstd) over n samples of N(mean, std²).
        let mut estimate = |mean: f32, std: f32| -> Result<(f32, f32, f32, f32)> {
            let noise: Vec<f32> = (0..n).map(|_| rng.sample::<f32, _>(StandardNormal)).collect();
            let u: Vec<f32> = noise.iter().map(|e| mean + std * e).collect();
            let u = Tensor::from_vec(u, (n, 1), &dev)?;
            let m = candle_core::Var::new(&[[mean]], &dev)?;
            let s = candle_core::Var::new(&[[std]], &dev)?;
            let (mb, sb) = (m.broadcast_as((n, 1))?, s.broadcast_as((n, 1))?);
            let h = squashed_entropy(&u, &mb, &sb, &low, &high)?.mean_all()?;
            let neg_log_p = squashed_gaussian_log_prob(&u, &mb, &sb, &low, &high)?
                .neg()?
                .mean_all()?;
            let grads = h.backward()?;
            let grad = |v: &candle_core::Var| -> Result<f32> {
                Ok(grads.get(v).expect("a gradient").flatten_all()?.to_vec1::<f32>()?[0])
            };
            Ok((h.to_scalar()?, neg_log_p.to_scalar()?, grad(&m)?, grad(&s)?))
        };
        // Inside the limits the estimate is −E[log π(a)] of the commands.
        let (h, neg_log_p, _, _) = estimate(0.8, 0.7)?;
        assert!(
            (h - neg_log_p).abs() < 0.01,
            "entropy {h} against −E[log π] {neg_log_p}"
        );
        // A mean deep in the upper tail: far less entropy than the
        // Gaussian's (1.419 + ln 0.5 = 0.726), and the bonus pulls the mean back.
        let (h, _, d_mean, _) = estimate(3.0, 0.5)?;
        assert!(h < -2.0, "entropy in the tail {h}");
        assert!(d_mean < -1.0, "d/dmean {d_mean}");
        // A std spreading the samples into both tails: the bonus narrows it,
        // where the Gaussian's entropy alone (d/dstd = 1/std = 0.5) widens it.
        let (_, _, _, d_std) = estimate(0.0, 2.0)?;
        assert!(d_std < 0.0, "d/dstd {d_std}");
        Ok(())
    }

    #[test]
    fn clipped_log_prob_is_the_density_inside_the_tail_mass_outside_and_flat_far_beyond() -> Result<()> {
        let dev = Device::Cpu;
        let (low, high) = ([-0.5f32, -1.0], [1.0f32, 1.0]);
        let lp = |x: [f32; 2], m: [f32; 2], s: [f32; 2]| -> Result<f32> {
            let t = |v: [f32; 2]| Tensor::new(&[v], &dev);
            clipped_gaussian_log_prob(&t(x)?, &t(m)?, &t(s)?, &low, &high)?
                .to_vec1::<f32>()
                .map(|v| v[0])
        };
        // Inside both limits: the Gaussian density.
        let plain = gaussian_log_prob(
            &Tensor::new(&[[0.3f32, -0.2]], &dev)?,
            &Tensor::new(&[[0.0f32, 0.1]], &dev)?,
            &Tensor::new(&[[0.5f32, 0.4]], &dev)?,
        )?
        .to_vec1::<f32>()?[0];
        assert!((lp([0.3, -0.2], [0.0, 0.1], [0.5, 0.4])? - plain).abs() < 1e-5);
        // At the upper limit with the mean on it: half the mass, log ½, plus
        // the other dimension's density at its mean.
        let other = -(0.4f32).ln() - 0.5 * (2.0 * std::f32::consts::PI).ln();
        let half = lp([1.0, 0.1], [1.0, 0.1], [0.5, 0.4])? - other;
        assert!((half - 0.5f32.ln()).abs() < 1e-5, "{half}");
        // Below the lower limit, mean one std above it: log Φ(−1) = log 0.158655.
        let tail = lp([-3.0, 0.1], [0.0, 0.1], [0.5, 0.4])? - other;
        assert!((tail - 0.158_655_f32.ln()).abs() < 1e-4, "{tail}");
        // A mean 6 std beyond the limit: every sample beyond it has log-prob ≈ 0.
        let far = lp([2.5, 0.1], [4.0, 0.1], [0.5, 0.4])? - other;
        assert!(far.abs() < 1e-6 && far <= 0.0, "{far}");
        // The gradient through the tail is finite and pushes the mean up
        // (more mass beyond the limit) for a sample at the limit.
        let mean = Var::new(&[[0.5f32, 0.1]], &dev)?;
        let out = clipped_gaussian_log_prob(
            &Tensor::new(&[[1.0f32, 0.1]], &dev)?,
            mean.as_tensor(),
            &Tensor::new(&[[0.5f32, 0.4]], &dev)?,
            &low,
            &high,
        )?;
        let grads = out.sum_all()?.backward()?;
        let g = grads
            .get(&mean)
            .map(|g| g.flatten_all())
            .transpose()?
            .map(|g| g.to_vec1::<f32>())
            .transpose()?;
        let g = g.unwrap_or_default();
        assert!(g[0].is_finite() && g[0] > 0.0, "{g:?}");
        Ok(())
    }

    #[test]
    fn gaussian_log_prob_matches_the_formula() -> Result<()> {
        let dev = Device::Cpu;
        let x = Tensor::new(&[[0.5f32, -1.0, 0.0]], &dev)?;
        let m = Tensor::new(&[[0.0f32, 0.0, 0.0]], &dev)?;
        let s = Tensor::new(&[[1.0f32, 2.0, 0.5]], &dev)?;
        let lp = gaussian_log_prob(&x, &m, &s)?.to_vec1::<f32>()?[0];
        let expect: f32 = [(0.5f32, 1.0f32), (-1.0, 2.0), (0.0, 0.5)]
            .iter()
            .map(|(x, s)| -0.5 * (x / s).powi(2) - s.ln() - 0.5 * (2.0 * std::f32::consts::PI).ln())
            .sum();
        assert!((lp - expect).abs() < 1e-5, "{lp} vs {expect}");
        Ok(())
    }
}
