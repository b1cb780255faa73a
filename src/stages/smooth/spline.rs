//! Stage 4: smoothing the hand path with cubic smoothing splines.
//!
//! The detector's positions are noisy even after outlier rejection (stage 3),
//! and interpolating them would make the arm replay that noise. Following the
//! paper, each image coordinate is fitted as a function of time by a *natural
//! cubic smoothing spline*: given strictly increasing times `t_i`, values
//! `y_i` and positive weights `w_i` (default 1), it is the function `f`
//! minimising
//!
//! ```text
//!     Σ_i w_i (y_i − f(t_i))²  +  λ ∫ f''(t)² dt
//! ```
//!
//! This is exactly the objective of SciPy's
//! `scipy.interpolate.make_smoothing_spline(x, y, w, lam)`: the weights enter
//! unsquared and unnormalised and λ is used as given, so the same `λ` and `w`
//! give the same curve (checked against SciPy in the tests, see
//! `tests/reference/`). λ therefore carries units of weight × value² × time³:
//! doubling all weights needs double the λ for the same curve.
//!
//! # Method
//!
//! The minimiser is a natural cubic spline with a knot at every `t_i`
//! (Reinsch 1967). Following Green & Silverman (*Nonparametric Regression and
//! Generalized Linear Models*, ch. 2–3) it is represented by its values `g`
//! at the knots and its second derivatives `γ` at the interior knots (γ = 0 at
//! both ends: "natural"). With the tridiagonal matrices `Q` (n × n−2, second
//! divided differences) and `R` (n−2 × n−2) of that book,
//!
//! ```text
//!     (R + λ QᵀW⁻¹Q) γ = Qᵀy,        g = y − λ W⁻¹ Q γ.
//! ```
//!
//! `M(λ) = R + λ QᵀW⁻¹Q` is symmetric positive definite and pentadiagonal,
//! so a banded LDLᵀ factorisation solves it in O(n).
//!
//! # Choosing λ: generalised cross-validation
//!
//! With `Lambda::Gcv`, λ minimises Craven & Wahba's score
//!
//! ```text
//!     V(λ) = n · RSS_w(λ) / tr(I − A(λ))²,      RSS_w = Σ w_i (y_i − g_i)²
//! ```
//!
//! where `A(λ)` is the smoother ("hat") matrix, `g = A y`. Since
//! `I − A = λ W⁻¹ Q M⁻¹ Qᵀ`, the trace is `λ · tr(M⁻¹ QᵀW⁻¹Q)`, and as
//! `QᵀW⁻¹Q` is pentadiagonal only the five central bands of `M⁻¹` are needed.
//! They come from the LDLᵀ factors by the backward recursion of Hutchinson &
//! de Hoog (1985), in O(n), without ever forming `M⁻¹`. Writing the residual
//! as `λ W⁻¹ Q γ` lets λ cancel from V, which keeps it well scaled at both
//! extremes of the search.
//!
//! V is minimised over log λ: a grid of [`GCV_GRID_STEP`] decades brackets
//! the best region, then golden-section search refines it to
//! [`GCV_TOLERANCE`] decades. The grid is centred on the data's natural scale
//! `λ₀ = tr R / tr(QᵀW⁻¹Q)` (≈ w·h³/9 for a uniform spacing `h`, where the
//! spline's equivalent kernel is about half a sample spacing wide) and spans
//! `λ₀ · 10^[−4, 4·log₁₀ n + 2]`: from a kernel ~0.06 sample spacings wide
//! (practically interpolation) to one ~2× the whole time span (practically the
//! least-squares line). The range thus follows the data's time span, spacing
//! and weights, so rescaling time or weights does not change the chosen curve.
//! Grid ties go to the smoother λ.
//!
//! SciPy's own GCV (`lam=None`) differs in two ways, so GCV-chosen λ agree
//! only approximately: it runs bounded Brent on λ itself over `(0, n)`,
//! which is not invariant to the units of time, and with weights its RSS is
//! unweighted, where this module uses the usual weighted score above.
//!
//! For a 2-D path both coordinates share one smoother matrix, so
//! [`PathSpline`] fits `x(t)` and `y(t)` with one λ minimising the joint score
//! `n (RSS_x + RSS_y) / tr(I − A)²`: the path is smoothed the same way in
//! both directions, as a geometric object should be.
//!
//! # Evaluation outside the data
//!
//! Before the first knot the spline holds the first fitted value, after the
//! last knot the last one (first derivative 0). The result drives an arm:
//! extrapolating a cubic (or even the end slope) would send it off towards
//! wherever the last movement pointed, whereas holding means it waits at the
//! first position before the movement starts and stays at the last one after
//! it ends.
//!
//! # Performance
//!
//! Fitting is O(n) (GCV: O(n) per trial λ, 50–80 trials). The live fixed-lag
//! smoother refits a short window every frame, so [`SplineWorkspace`] keeps
//! the band storage between fits and [`SmoothingSpline::refit`] /
//! [`PathSpline::refit`] reuse the spline's own buffers: a refit of a window
//! no longer than earlier ones allocates nothing.

use thiserror::Error;

/// Width of a GCV grid step, in decades of λ.
pub const GCV_GRID_STEP: f64 = 0.25;
/// Final width of the golden-section bracket, in decades of λ.
pub const GCV_TOLERANCE: f64 = 1e-3;
/// Decades below the natural scale λ₀ where the GCV search starts.
const GCV_DECADES_BELOW: f64 = 4.0;
/// Decades above λ₀·n⁴ (the line limit) where the GCV search ends.
const GCV_DECADES_ABOVE: f64 = 2.0;
/// 1/φ, the golden-section shrink factor.
const INV_PHI: f64 = 0.618_033_988_749_894_9;

/// How the smoothing parameter λ is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub enum Lambda {
    /// Minimise the generalised cross-validation score (see the module docs).
    #[default]
    Gcv,
    /// Use this λ: positive and finite, in the units of the objective
    /// (weight × value² × time³), the same as SciPy's `lam`.
    Fixed(f64),
}

/// Why a spline could not be fitted.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SplineError {
    /// No data at all: there is nothing to fit.
    #[error("no data points: a spline needs at least one")]
    Empty,
    /// An input slice has a different length from the times.
    #[error("`{name}` has {got} values but `t` has {expected}")]
    LengthMismatch {
        /// Which input (`"y"`, `"x"`, `"w"`).
        name: &'static str,
        /// Length of `t`.
        expected: usize,
        /// Length of the offending slice.
        got: usize,
    },
    /// An input value is NaN or infinite.
    #[error("`{name}[{index}]` is not finite ({value})")]
    NonFinite {
        /// Which input (`"t"`, `"y"`, `"x"`, `"w"`).
        name: &'static str,
        /// Position of the value.
        index: usize,
        /// The value itself.
        value: f64,
    },
    /// Times must be strictly increasing.
    #[error("times must be strictly increasing: t[{index}] = {current} follows {previous}")]
    NotIncreasing {
        /// Index of the first time that is not greater than its predecessor.
        index: usize,
        /// `t[index − 1]`.
        previous: f64,
        /// `t[index]`.
        current: f64,
    },
    /// Two consecutive times are so close (or far) that 1/step is not representable.
    #[error("time step t[{index}] − t[{}] = {step:e} is too extreme to use", .index - 1)]
    DegenerateStep {
        /// Index of the later time of the step.
        index: usize,
        /// The step `t[index] − t[index − 1]`.
        step: f64,
    },
    /// A weight is zero, negative, or too small for its reciprocal to be finite.
    #[error("weight w[{index}] = {value} must be positive (with a finite reciprocal)")]
    InvalidWeight {
        /// Position of the weight.
        index: usize,
        /// The weight.
        value: f64,
    },
    /// `Lambda::Fixed` got a λ that is not positive and finite.
    #[error("smoothing parameter λ must be positive and finite, got {0}")]
    InvalidLambda(f64),
    /// The banded system lost positive definiteness in floating point
    /// (only possible for absurd scales, e.g. λ or 1/step near overflow).
    #[error("the spline system is numerically singular at λ = {lambda:e}")]
    Singular {
        /// The λ at which factorisation failed.
        lambda: f64,
    },
    /// GCV could not evaluate its score anywhere in its search range.
    #[error("GCV failed: no λ in [{low:e}, {high:e}] gave a usable score")]
    GcvFailed {
        /// Lower end of the λ search range.
        low: f64,
        /// Upper end of the λ search range.
        high: f64,
    },
}

/// Scratch storage for fitting, kept between fits to avoid reallocating.
///
/// All vectors are resized (never shrunk) to the current problem: `n` knots,
/// `m = n − 2` interior unknowns.
#[derive(Debug, Clone, Default)]
pub struct SplineWorkspace {
    /// `1 / (t[i+1] − t[i])`, length n − 1.
    inv_h: Vec<f64>,
    /// `1 / w[i]`, length n.
    inv_w: Vec<f64>,
    /// Bands 0, 1, 2 of P = QᵀW⁻¹Q (row k holds `P[k][k]`, `P[k][k+1]`, `P[k][k+2]`).
    p: Vec<[f64; 3]>,
    /// Bands 0, 1 of R.
    r: Vec<[f64; 2]>,
    /// LDLᵀ factor of M(λ): row k holds `D[k]`, `L[k+1][k]`, `L[k+2][k]`.
    ldl: Vec<[f64; 3]>,
    /// Qᵀy per coordinate.
    qty: [Vec<f64>; 2],
    /// Interior second derivatives γ per coordinate.
    gamma: [Vec<f64>; 2],
}

/// Score of one trial λ.
#[derive(Debug, Clone, Copy)]
struct Trial {
    /// GCV score V(λ) (joint over coordinates).
    gcv: f64,
    /// Effective degrees of freedom tr A(λ).
    edf: f64,
}

impl SplineWorkspace {
    /// An empty workspace; it grows on first use.
    pub fn new() -> Self {
        Self::default()
    }

    /// Fills the λ-independent parts: spacings, weights, the bands of R and P.
    /// Inputs must already be validated and have n ≥ 3.
    fn setup(&mut self, t: &[f64], w: Option<&[f64]>) {
        let n = t.len();
        let m = n - 2;
        self.inv_h.clear();
        self.inv_h.extend(t.windows(2).map(|p| 1.0 / (p[1] - p[0])));
        self.inv_w.clear();
        match w {
            Some(w) => self.inv_w.extend(w.iter().map(|w| 1.0 / w)),
            None => self.inv_w.resize(n, 1.0),
        }
        let (ih, iw) = (&self.inv_h, &self.inv_w);
        self.p.clear();
        self.r.clear();
        for k in 0..m {
            // Interior unknown k sits at knot j = k + 1; column j of Q is
            // (1/h[j−1], −1/h[j−1] − 1/h[j], 1/h[j]) at rows j−1, j, j+1, so
            // column j overlaps columns j+1 (rows j, j+1) and j+2 (row j+1).
            let j = k + 1;
            let (a, b) = (ih[j - 1], ih[j]);
            let p0 = a * a * iw[j - 1] + (a + b) * (a + b) * iw[j] + b * b * iw[j + 1];
            let p1 = if k + 1 < m {
                -(a + b) * b * iw[j] - b * (b + ih[j + 1]) * iw[j + 1]
            } else {
                0.0
            };
            let p2 = if k + 2 < m {
                b * ih[j + 1] * iw[j + 1]
            } else {
                0.0
            };
            self.p.push([p0, p1, p2]);
            let r1 = if k + 1 < m {
                (t[j + 1] - t[j]) / 6.0
            } else {
                0.0
            };
            self.r.push([(t[j + 1] - t[j - 1]) / 3.0, r1]);
        }
        for c in 0..2 {
            self.gamma[c].clear();
            self.gamma[c].resize(m, 0.0);
        }
    }

    /// Stores Qᵀy for coordinate `c` (the slope change at each interior knot).
    fn set_rhs(&mut self, c: usize, y: &[f64]) {
        let ih = &self.inv_h;
        let qty = &mut self.qty[c];
        qty.clear();
        qty.extend(
            (1..y.len() - 1).map(|j| (y[j + 1] - y[j]) * ih[j] - (y[j] - y[j - 1]) * ih[j - 1]),
        );
    }

    /// The natural λ scale tr R / tr P, where penalty and data terms balance.
    fn lambda_scale(&self) -> f64 {
        let tr_r: f64 = self.r.iter().map(|r| r[0]).sum();
        let tr_p: f64 = self.p.iter().map(|p| p[0]).sum();
        tr_r / tr_p
    }

    /// LDLᵀ factorisation of the pentadiagonal M(λ) = R + λP.
    fn factor(&mut self, lambda: f64) -> Result<(), SplineError> {
        self.ldl.clear();
        // (D, L1, L2) of the previous two rows; missing rows contribute zero.
        let (mut prev1, mut prev2) = ([0.0; 3], [0.0; 3]);
        for (p, r) in self.p.iter().zip(&self.r) {
            let a = r[0] + lambda * p[0];
            let b = r[1] + lambda * p[1];
            let c = lambda * p[2];
            // prev1 = row k−1, prev2 = row k−2: their L entries reaching row k
            // are prev1[1] (L[k][k−1]) and prev2[2] (L[k][k−2]).
            let d = a - prev1[1] * prev1[1] * prev1[0] - prev2[2] * prev2[2] * prev2[0];
            if !(d > 0.0 && d.is_finite()) {
                return Err(SplineError::Singular { lambda });
            }
            let l1 = (b - prev1[1] * prev1[2] * prev1[0]) / d;
            let l2 = c / d;
            let row = [d, l1, l2];
            self.ldl.push(row);
            prev2 = prev1;
            prev1 = row;
        }
        Ok(())
    }

    /// Solves M γ = Qᵀy for coordinate `c` with the current factor.
    fn solve(&mut self, c: usize) {
        let (ldl, qty, gamma) = (&self.ldl, &self.qty[c], &mut self.gamma[c]);
        let m = ldl.len();
        // Forward: L z = rhs, then z /= D.
        for k in 0..m {
            let mut z = qty[k];
            if k >= 1 {
                z -= ldl[k - 1][1] * gamma[k - 1];
            }
            if k >= 2 {
                z -= ldl[k - 2][2] * gamma[k - 2];
            }
            gamma[k] = z;
        }
        for (g, row) in gamma.iter_mut().zip(ldl) {
            *g /= row[0];
        }
        // Backward: Lᵀ γ = z.
        for k in (0..m).rev() {
            let mut g = gamma[k];
            if k + 1 < m {
                g -= ldl[k][1] * gamma[k + 1];
            }
            if k + 2 < m {
                g -= ldl[k][2] * gamma[k + 2];
            }
            gamma[k] = g;
        }
    }

    /// tr(M⁻¹ P) from the central bands of Σ = M⁻¹ (Hutchinson & de Hoog).
    ///
    /// With M = UᵀDU (U = Lᵀ unit upper), UΣ = D⁻¹U⁻ᵀ gives for j ≥ i
    /// `Σ[i][j] = δ_ij / D[i] − U[i][i+1] Σ[i+1][j] − U[i][i+2] Σ[i+2][j]`,
    /// which only needs band elements of later rows; sweeping i downwards
    /// and keeping two rows is enough.
    fn trace_inv_m_p(&self) -> f64 {
        // (Σ[i][i], Σ[i][i+1]) for rows i+1 and i+2.
        let (mut next1, mut next2) = ([0.0f64; 2], [0.0f64; 2]);
        let mut trace = 0.0;
        for (row, p) in self.ldl.iter().zip(&self.p).rev() {
            let [d, u1, u2] = *row;
            let s2 = -u1 * next1[1] - u2 * next2[0];
            let s1 = -u1 * next1[0] - u2 * next1[1];
            let s0 = 1.0 / d - u1 * s1 - u2 * s2;
            trace += s0 * p[0] + 2.0 * (s1 * p[1] + s2 * p[2]);
            next2 = next1;
            next1 = [s0, s1];
        }
        trace
    }

    /// `(Qγ)[i]` for coordinate `c`, so that the residual at knot i is
    /// `λ/w_i · (Qγ)[i]` (proportional to the jump of f''' there).
    #[inline]
    fn q_gamma(&self, c: usize, i: usize) -> f64 {
        let gamma = &self.gamma[c];
        let m = gamma.len();
        // γ in full knot indexing: 0 at both ends.
        let full = |j: usize| if j >= 1 && j <= m { gamma[j - 1] } else { 0.0 };
        let mut v = 0.0;
        if i + 1 < m + 2 {
            v += (full(i + 1) - full(i)) * self.inv_h[i];
        }
        if i >= 1 {
            v -= (full(i) - full(i - 1)) * self.inv_h[i - 1];
        }
        v
    }

    /// Factorises, solves `dims` coordinates and scores λ.
    fn trial(&mut self, lambda: f64, dims: usize) -> Result<Trial, SplineError> {
        self.factor(lambda)?;
        let n = self.inv_w.len();
        // RSS_w / λ² = Σ (Qγ)² / w, summed over coordinates.
        let mut rss = 0.0;
        for c in 0..dims {
            self.solve(c);
            for i in 0..n {
                let q = self.q_gamma(c, i);
                rss += q * q * self.inv_w[i];
            }
        }
        let tr = self.trace_inv_m_p();
        // Non-finite only at absurd scales; the search then skips this λ and
        // a fixed-λ fit just reports no score.
        let gcv = n as f64 * rss / (tr * tr);
        let edf = n as f64 - lambda * tr;
        Ok(Trial { gcv, edf })
    }

    /// Minimises the GCV score over log λ; returns the λ found.
    fn gcv_search(&mut self, n: usize, dims: usize) -> Result<f64, SplineError> {
        let lambda0 = self.lambda_scale();
        let lo = -GCV_DECADES_BELOW;
        let hi = 4.0 * (n as f64).log10() + GCV_DECADES_ABOVE;
        let mut score = |s: f64| {
            self.trial(lambda0 * 10f64.powf(s), dims)
                .ok()
                .filter(|t| t.gcv.is_finite())
                .map_or(f64::INFINITY, |t| t.gcv)
        };

        // Grid from smooth to rough so that exact ties keep the smoother λ.
        let steps = ((hi - lo) / GCV_GRID_STEP).ceil().max(1.0) as usize;
        let step = (hi - lo) / steps as f64;
        let (mut best_s, mut best_v) = (hi, f64::INFINITY);
        for i in 0..=steps {
            let s = hi - i as f64 * step;
            let v = score(s);
            if v < best_v {
                (best_s, best_v) = (s, v);
            }
        }
        if !best_v.is_finite() {
            return Err(SplineError::GcvFailed {
                low: lambda0 * 10f64.powf(lo),
                high: lambda0 * 10f64.powf(hi),
            });
        }

        // Golden section inside the grid cells either side of the best point.
        let (mut a, mut b) = ((best_s - step).max(lo), (best_s + step).min(hi));
        let mut x1 = b - INV_PHI * (b - a);
        let mut x2 = a + INV_PHI * (b - a);
        let (mut f1, mut f2) = (score(x1), score(x2));
        while b - a > GCV_TOLERANCE {
            if f1 < f2 {
                (b, x2, f2) = (x2, x1, f1);
                x1 = b - INV_PHI * (b - a);
                f1 = score(x1);
            } else {
                (a, x1, f1) = (x1, x2, f2);
                x2 = a + INV_PHI * (b - a);
                f2 = score(x2);
            }
        }
        for (s, v) in [(x1, f1), (x2, f2)] {
            if v < best_v {
                (best_s, best_v) = (s, v);
            }
        }
        Ok(lambda0 * 10f64.powf(best_s))
    }

    /// Picks λ (validated or by GCV) and leaves the workspace solved at it.
    fn choose_and_solve(
        &mut self,
        lambda: Lambda,
        n: usize,
        dims: usize,
    ) -> Result<(f64, Trial), SplineError> {
        let lambda = match lambda {
            Lambda::Fixed(l) => l,
            Lambda::Gcv => self.gcv_search(n, dims)?,
        };
        let trial = self.trial(lambda, dims)?;
        Ok((lambda, trial))
    }

    /// Copies the solved coordinate `c` into `out`.
    fn write(
        &self,
        c: usize,
        t: &[f64],
        y: &[f64],
        lambda: f64,
        trial: Trial,
        out: &mut SmoothingSpline,
    ) {
        out.knots.clear();
        out.knots.extend_from_slice(t);
        out.values.clear();
        out.values
            .extend((0..t.len()).map(|i| y[i] - lambda * self.inv_w[i] * self.q_gamma(c, i)));
        out.second.clear();
        out.second.push(0.0);
        out.second.extend_from_slice(&self.gamma[c]);
        out.second.push(0.0);
        out.lambda = lambda;
        out.edf = trial.edf;
        out.gcv = trial.gcv.is_finite().then_some(trial.gcv);
    }
}

/// Checks everything `fit` relies on; `ys` are the value slices with their names.
fn validate(
    t: &[f64],
    ys: &[(&'static str, &[f64])],
    w: Option<&[f64]>,
    lambda: Lambda,
) -> Result<(), SplineError> {
    if let Lambda::Fixed(l) = lambda {
        if !(l > 0.0 && l.is_finite()) {
            return Err(SplineError::InvalidLambda(l));
        }
    }
    let n = t.len();
    if n == 0 {
        return Err(SplineError::Empty);
    }
    let w_named = w.map(|w| ("w", w));
    for &(name, v) in ys.iter().chain(w_named.iter()) {
        if v.len() != n {
            return Err(SplineError::LengthMismatch {
                name,
                expected: n,
                got: v.len(),
            });
        }
    }
    for &(name, v) in std::iter::once(&("t", t)).chain(ys).chain(w_named.iter()) {
        if let Some((index, &value)) = v.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(SplineError::NonFinite { name, index, value });
        }
    }
    for (i, p) in t.windows(2).enumerate() {
        let index = i + 1;
        let step = p[1] - p[0];
        if step <= 0.0 {
            return Err(SplineError::NotIncreasing {
                index,
                previous: p[0],
                current: p[1],
            });
        }
        // 1/h appears squared in QᵀW⁻¹Q; also catch steps that overflow.
        if !step.is_finite() || !(1.0 / (step * step)).is_finite() {
            return Err(SplineError::DegenerateStep { index, step });
        }
    }
    if let Some(w) = w {
        if let Some((index, &value)) = w
            .iter()
            .enumerate()
            .find(|(_, &w)| !(w > 0.0 && (1.0 / w).is_finite()))
        {
            return Err(SplineError::InvalidWeight { index, value });
        }
    }
    Ok(())
}

/// A fitted natural cubic smoothing spline of one coordinate over time.
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothingSpline {
    /// The data times (knots), strictly increasing, at least one.
    knots: Vec<f64>,
    /// Fitted values at the knots.
    values: Vec<f64>,
    /// Second derivatives at the knots (0 at both ends).
    second: Vec<f64>,
    lambda: f64,
    edf: f64,
    gcv: Option<f64>,
}

impl SmoothingSpline {
    /// Fits a smoothing spline to `y` over times `t` with optional weights `w`.
    ///
    /// Small inputs are handled without smoothing freedom: one point gives a
    /// constant, two a straight line (λ is irrelevant for both; see
    /// [`lambda`](Self::lambda)). From three points on the fit is the full
    /// smoothing spline (SciPy insists on five).
    pub fn fit(
        t: &[f64],
        y: &[f64],
        w: Option<&[f64]>,
        lambda: Lambda,
    ) -> Result<Self, SplineError> {
        Self::fit_with(&mut SplineWorkspace::new(), t, y, w, lambda)
    }

    /// Like [`fit`](Self::fit), reusing `ws` for the scratch storage.
    pub fn fit_with(
        ws: &mut SplineWorkspace,
        t: &[f64],
        y: &[f64],
        w: Option<&[f64]>,
        lambda: Lambda,
    ) -> Result<Self, SplineError> {
        let mut out = Self::empty();
        out.refit(ws, t, y, w, lambda)?;
        Ok(out)
    }

    /// Refits in place, reusing this spline's buffers and `ws`.
    ///
    /// On error `self` is left unchanged.
    pub fn refit(
        &mut self,
        ws: &mut SplineWorkspace,
        t: &[f64],
        y: &[f64],
        w: Option<&[f64]>,
        lambda: Lambda,
    ) -> Result<(), SplineError> {
        validate(t, &[("y", y)], w, lambda)?;
        if t.len() <= 2 {
            self.set_trivial(t, y, lambda);
            return Ok(());
        }
        ws.setup(t, w);
        ws.set_rhs(0, y);
        let (lambda, trial) = ws.choose_and_solve(lambda, t.len(), 1)?;
        ws.write(0, t, y, lambda, trial, self);
        Ok(())
    }

    fn empty() -> Self {
        Self {
            knots: Vec::new(),
            values: Vec::new(),
            second: Vec::new(),
            lambda: f64::NAN,
            edf: 0.0,
            gcv: None,
        }
    }

    /// n ≤ 2: the constant or the line through the points has zero penalty
    /// and zero residual, so it is the minimiser for every λ.
    fn set_trivial(&mut self, t: &[f64], y: &[f64], lambda: Lambda) {
        self.knots.clear();
        self.knots.extend_from_slice(t);
        self.values.clear();
        self.values.extend_from_slice(y);
        self.second.clear();
        self.second.resize(t.len(), 0.0);
        self.lambda = match lambda {
            Lambda::Fixed(l) => l,
            Lambda::Gcv => f64::INFINITY,
        };
        self.edf = t.len() as f64;
        self.gcv = None;
    }

    /// The λ used: the fixed one, or the one GCV chose.
    ///
    /// With fewer than three points and `Lambda::Gcv` there is nothing to
    /// choose (every λ gives the same constant or line) and this returns
    /// `f64::INFINITY`, the least-squares-line limit.
    pub fn lambda(&self) -> f64 {
        self.lambda
    }

    /// Effective degrees of freedom tr A(λ): from 2 (a line) to n (interpolation).
    pub fn edf(&self) -> f64 {
        self.edf
    }

    /// The GCV score V(λ) at the λ used (`None` for fewer than three points,
    /// where it is 0/0, or if it overflowed). For a [`PathSpline`] this is
    /// the joint score.
    pub fn gcv_score(&self) -> Option<f64> {
        self.gcv
    }

    /// The knots (the data times).
    pub fn knots(&self) -> &[f64] {
        &self.knots
    }

    /// The fitted values at the knots.
    pub fn fitted(&self) -> &[f64] {
        &self.values
    }

    /// The interval `i` (knots i, i+1) holding `t`, with `s = t − t_i` and
    /// the interval's [`coefficients`](Self::coefficients); `None` outside
    /// `[t_0, t_{n−1}]`, at NaN, or with a single knot.
    #[inline]
    fn piece(&self, t: f64) -> Option<(usize, f64, (f64, f64, f64))> {
        let n = self.knots.len();
        if n < 2 || !(t >= self.knots[0] && t <= self.knots[n - 1]) {
            return None;
        }
        // First knot > t, minus one, kept inside the last interval at t = t_{n−1}.
        let i = (self.knots.partition_point(|&k| k <= t) - 1).min(n - 2);
        Some((i, t - self.knots[i], self.coefficients(i)))
    }

    /// Cubic coefficients (b, c, d) of interval `i`: f = g_i + b s + c s² + d s³.
    #[inline]
    fn coefficients(&self, i: usize) -> (f64, f64, f64) {
        let h = self.knots[i + 1] - self.knots[i];
        let (g0, g1) = (self.values[i], self.values[i + 1]);
        let (c0, c1) = (self.second[i], self.second[i + 1]);
        let b = (g1 - g0) / h - h * (2.0 * c0 + c1) / 6.0;
        (b, 0.5 * c0, (c1 - c0) / (6.0 * h))
    }

    /// The spline at `t`; outside the knot range, the nearest end value
    /// (the arm waits rather than extrapolating). NaN gives NaN, and so
    /// does a spline with no data yet.
    pub fn eval(&self, t: f64) -> f64 {
        if t.is_nan() {
            return f64::NAN;
        }
        match self.piece(t) {
            Some((i, s, (b, c, d))) => self.values[i] + s * (b + s * (c + s * d)),
            None if self.knots.is_empty() => f64::NAN,
            None if t < self.knots[0] => self.values[0],
            None => self.values[self.values.len() - 1],
        }
    }

    /// The first derivative at `t`; 0 outside the knot range, matching the
    /// held end values of [`eval`](Self::eval). NaN gives NaN.
    pub fn eval_derivative(&self, t: f64) -> f64 {
        if t.is_nan() {
            return f64::NAN;
        }
        match self.piece(t) {
            Some((_, s, (b, c, d))) => b + s * (2.0 * c + 3.0 * d * s),
            None => 0.0,
        }
    }
}

/// A 2-D path `(x(t), y(t))`, both coordinates smoothed with one shared λ.
#[derive(Debug, Clone, PartialEq)]
pub struct PathSpline {
    /// Horizontal coordinate over time.
    pub x: SmoothingSpline,
    /// Vertical coordinate over time.
    pub y: SmoothingSpline,
}

impl PathSpline {
    /// Fits x and y with ONE shared λ. With `Lambda::Gcv` the λ minimises the
    /// joint GCV score (RSS of x plus RSS of y over the same trace, since both
    /// share the same smoother matrix A(λ)).
    pub fn fit(t: &[f64], x: &[f64], y: &[f64], lambda: Lambda) -> Result<Self, SplineError> {
        let mut out = Self::unfitted();
        out.refit(&mut SplineWorkspace::new(), t, x, y, None, lambda)?;
        Ok(out)
    }

    /// A path with no data yet, for [`refit`](Self::refit) to fill: until
    /// then [`eval`](Self::eval) gives NaN (and the velocity zero).
    pub fn unfitted() -> Self {
        Self {
            x: SmoothingSpline::empty(),
            y: SmoothingSpline::empty(),
        }
    }

    /// Fits in place (optional weights shared by both coordinates), reusing
    /// the buffers of `self` and the scratch storage `ws`; on error `self`
    /// is left unchanged.
    pub fn refit(
        &mut self,
        ws: &mut SplineWorkspace,
        t: &[f64],
        x: &[f64],
        y: &[f64],
        w: Option<&[f64]>,
        lambda: Lambda,
    ) -> Result<(), SplineError> {
        validate(t, &[("x", x), ("y", y)], w, lambda)?;
        if t.len() <= 2 {
            self.x.set_trivial(t, x, lambda);
            self.y.set_trivial(t, y, lambda);
            return Ok(());
        }
        ws.setup(t, w);
        ws.set_rhs(0, x);
        ws.set_rhs(1, y);
        let (lambda, trial) = ws.choose_and_solve(lambda, t.len(), 2)?;
        ws.write(0, t, x, lambda, trial, &mut self.x);
        ws.write(1, t, y, lambda, trial, &mut self.y);
        Ok(())
    }

    /// The shared λ (see [`SmoothingSpline::lambda`]).
    pub fn lambda(&self) -> f64 {
        self.x.lambda
    }

    /// The path at `t` (held at the ends outside the data's time range).
    pub fn eval(&self, t: f64) -> (f64, f64) {
        (self.x.eval(t), self.y.eval(t))
    }

    /// The velocity at `t` (zero outside the data's time range).
    pub fn eval_derivative(&self, t: f64) -> (f64, f64) {
        (self.x.eval_derivative(t), self.y.eval_derivative(t))
    }

    /// The knots (the data times).
    pub fn knots(&self) -> &[f64] {
        self.x.knots()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    use crate::rng::SplitMix64 as Rng;

    /// ~30 fps timestamps with jitter.
    fn times(rng: &mut Rng, n: usize, start: f64) -> Vec<f64> {
        (0..n)
            .map(|i| start + (i as f64 + rng.range(-0.3, 0.3)) / 30.0)
            .collect()
    }

    fn noisy_sine(rng: &mut Rng, t: &[f64], noise: f64) -> Vec<f64> {
        t.iter()
            .map(|&t| 100.0 * (4.0 * t).sin() + noise * rng.normal())
            .collect()
    }

    fn range(v: &[f64]) -> f64 {
        v.iter().cloned().fold(f64::NEG_INFINITY, f64::max)
            - v.iter().cloned().fold(f64::INFINITY, f64::min)
    }

    // ---------- dense brute force (O(n³), tests only) ----------

    fn dense_inverse(a: &[Vec<f64>]) -> Vec<Vec<f64>> {
        let n = a.len();
        let mut m: Vec<Vec<f64>> = a
            .iter()
            .enumerate()
            .map(|(i, row)| {
                let mut r = row.clone();
                r.extend((0..n).map(|j| if i == j { 1.0 } else { 0.0 }));
                r
            })
            .collect();
        for col in 0..n {
            let piv = (col..n)
                .max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))
                .unwrap();
            m.swap(col, piv);
            let d = m[col][col];
            m[col].iter_mut().for_each(|v| *v /= d);
            for r in 0..n {
                if r != col {
                    let f = m[r][col];
                    let pivot_row = m[col].clone();
                    m[r].iter_mut()
                        .zip(&pivot_row)
                        .for_each(|(v, p)| *v -= f * p);
                }
            }
        }
        m.into_iter().map(|r| r[n..].to_vec()).collect()
    }

    fn matmul(a: &[Vec<f64>], b: &[Vec<f64>]) -> Vec<Vec<f64>> {
        a.iter()
            .map(|row| {
                (0..b[0].len())
                    .map(|j| row.iter().zip(b).map(|(x, br)| x * br[j]).sum())
                    .collect()
            })
            .collect()
    }

    fn transpose(a: &[Vec<f64>]) -> Vec<Vec<f64>> {
        (0..a[0].len())
            .map(|j| a.iter().map(|r| r[j]).collect())
            .collect()
    }

    /// Dense Q (n × n−2) and R (n−2 × n−2) of Green & Silverman.
    fn dense_q_r(t: &[f64]) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let n = t.len();
        let h: Vec<f64> = t.windows(2).map(|p| p[1] - p[0]).collect();
        let mut q = vec![vec![0.0; n - 2]; n];
        let mut r = vec![vec![0.0; n - 2]; n - 2];
        for j in 1..n - 1 {
            q[j - 1][j - 1] = 1.0 / h[j - 1];
            q[j][j - 1] = -1.0 / h[j - 1] - 1.0 / h[j];
            q[j + 1][j - 1] = 1.0 / h[j];
            r[j - 1][j - 1] = (h[j - 1] + h[j]) / 3.0;
            if j < n - 2 {
                r[j - 1][j] = h[j] / 6.0;
                r[j][j - 1] = h[j] / 6.0;
            }
        }
        (q, r)
    }

    /// Dense smoother matrix A = (W + λK)⁻¹W with K = QR⁻¹Qᵀ.
    fn dense_smoother(t: &[f64], w: &[f64], lambda: f64) -> Vec<Vec<f64>> {
        let n = t.len();
        let (q, r) = dense_q_r(t);
        let k = matmul(&matmul(&q, &dense_inverse(&r)), &transpose(&q));
        let lhs: Vec<Vec<f64>> = (0..n)
            .map(|i| {
                (0..n)
                    .map(|j| lambda * k[i][j] + if i == j { w[i] } else { 0.0 })
                    .collect()
            })
            .collect();
        let inv = dense_inverse(&lhs);
        inv.iter()
            .map(|row| row.iter().zip(w).map(|(a, w)| a * w).collect())
            .collect()
    }

    fn random_problem(rng: &mut Rng, n: usize) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
        let mut t = vec![rng.range(-1.0, 1.0)];
        for _ in 1..n {
            let last = t[t.len() - 1];
            t.push(last + rng.range(0.01, 0.2));
        }
        let y = (0..n).map(|_| rng.range(-5.0, 5.0)).collect();
        let w = (0..n).map(|_| rng.range(0.2, 3.0)).collect();
        (t, y, w)
    }

    #[test]
    fn banded_trace_matches_dense_inverse() {
        let mut rng = Rng::new(1);
        for n in 3..=12 {
            let (t, _, w) = random_problem(&mut rng, n);
            let mut ws = SplineWorkspace::new();
            ws.setup(&t, Some(&w));
            for lambda in [1e-6, 1e-3, 1.0, 1e3] {
                ws.factor(lambda).unwrap();
                let fast = ws.trace_inv_m_p();
                // Dense M = R + λ QᵀW⁻¹Q and P, then tr(M⁻¹P).
                let (q, r) = dense_q_r(&t);
                let winv_q: Vec<Vec<f64>> = q
                    .iter()
                    .zip(&w)
                    .map(|(row, w)| row.iter().map(|v| v / w).collect())
                    .collect();
                let p = matmul(&transpose(&q), &winv_q);
                let m: Vec<Vec<f64>> = r
                    .iter()
                    .zip(&p)
                    .map(|(rr, pr)| rr.iter().zip(pr).map(|(a, b)| a + lambda * b).collect())
                    .collect();
                let mp = matmul(&dense_inverse(&m), &p);
                let slow: f64 = (0..n - 2).map(|i| mp[i][i]).sum();
                assert!(
                    (fast - slow).abs() <= 1e-9 * slow.abs(),
                    "n={n} λ={lambda}: {fast} vs {slow}"
                );
            }
        }
    }

    #[test]
    fn fit_edf_and_gcv_match_dense_smoother_matrix() {
        let mut rng = Rng::new(2);
        for n in [3, 4, 5, 8, 15] {
            let (t, y, w) = random_problem(&mut rng, n);
            for lambda in [1e-5, 1e-2, 10.0] {
                let s = SmoothingSpline::fit(&t, &y, Some(&w), Lambda::Fixed(lambda)).unwrap();
                let a = dense_smoother(&t, &w, lambda);
                let g: Vec<f64> = a
                    .iter()
                    .map(|row| row.iter().zip(&y).map(|(a, y)| a * y).sum())
                    .collect();
                for (got, want) in s.fitted().iter().zip(&g) {
                    assert!((got - want).abs() < 1e-9 * range(&y), "n={n} λ={lambda}");
                }
                let tr: f64 = (0..n).map(|i| a[i][i]).sum();
                assert!(
                    (s.edf() - tr).abs() < 1e-9 * n as f64,
                    "edf {} vs {tr}",
                    s.edf()
                );
                let rss: f64 = (0..n).map(|i| w[i] * (y[i] - g[i]).powi(2)).sum();
                let v = n as f64 * rss / (n as f64 - tr).powi(2);
                let got = s.gcv_score().unwrap();
                assert!((got - v).abs() <= 1e-7 * v, "gcv {got} vs {v}");
            }
        }
    }

    #[test]
    fn input_errors_are_reported_with_their_data() {
        let t = [0.0, 1.0, 2.0, 3.0];
        let y = [1.0, 2.0, 0.0, 1.0];
        let fit = |t: &[f64], y: &[f64], w: Option<&[f64]>, l| {
            SmoothingSpline::fit(t, y, w, l).unwrap_err()
        };
        assert_eq!(fit(&[], &[], None, Lambda::Gcv), SplineError::Empty);
        assert_eq!(
            fit(&t, &y[..3], None, Lambda::Gcv),
            SplineError::LengthMismatch {
                name: "y",
                expected: 4,
                got: 3
            }
        );
        assert_eq!(
            fit(&t, &y, Some(&[1.0; 5]), Lambda::Gcv),
            SplineError::LengthMismatch {
                name: "w",
                expected: 4,
                got: 5
            }
        );
        assert_eq!(
            fit(&[0.0, 1.0, 1.0, 3.0], &y, None, Lambda::Gcv),
            SplineError::NotIncreasing {
                index: 2,
                previous: 1.0,
                current: 1.0
            }
        );
        assert!(matches!(
            fit(&[0.0, f64::NAN, 2.0, 3.0], &y, None, Lambda::Gcv),
            SplineError::NonFinite {
                name: "t",
                index: 1,
                ..
            }
        ));
        assert!(matches!(
            fit(&t, &[1.0, 2.0, f64::INFINITY, 1.0], None, Lambda::Gcv),
            SplineError::NonFinite {
                name: "y",
                index: 2,
                ..
            }
        ));
        assert_eq!(
            fit(&t, &y, Some(&[1.0, 0.0, 1.0, 1.0]), Lambda::Gcv),
            SplineError::InvalidWeight {
                index: 1,
                value: 0.0
            }
        );
        assert_eq!(
            fit(&t, &y, Some(&[1.0, 1.0, 1.0, -2.0]), Lambda::Gcv),
            SplineError::InvalidWeight {
                index: 3,
                value: -2.0
            }
        );
        assert_eq!(
            fit(&[0.0, 1e-200, 1.0, 2.0], &y, None, Lambda::Gcv),
            SplineError::DegenerateStep {
                index: 1,
                step: 1e-200
            }
        );
        for bad in [0.0, -1.0, f64::INFINITY] {
            assert_eq!(
                fit(&t, &y, None, Lambda::Fixed(bad)),
                SplineError::InvalidLambda(bad)
            );
        }
        assert!(
            matches!(fit(&t, &y, None, Lambda::Fixed(f64::NAN)), SplineError::InvalidLambda(l) if l.is_nan())
        );
        assert_eq!(
            PathSpline::fit(&t, &y, &y[..2], Lambda::Gcv).unwrap_err(),
            SplineError::LengthMismatch {
                name: "y",
                expected: 4,
                got: 2
            }
        );
        // Errors read well, with the index.
        let msg = fit(&[0.0, 2.0, 1.0, 3.0], &y, None, Lambda::Gcv).to_string();
        assert!(msg.contains("t[2]"), "{msg}");
    }

    #[test]
    fn one_point_is_a_constant_and_two_points_a_line() {
        let s = SmoothingSpline::fit(&[2.0], &[5.0], None, Lambda::Gcv).unwrap();
        for t in [-1.0, 2.0, 9.0] {
            assert_eq!(s.eval(t), 5.0);
            assert_eq!(s.eval_derivative(t), 0.0);
        }
        assert_eq!(s.lambda(), f64::INFINITY);
        assert_eq!(s.gcv_score(), None);

        let s = SmoothingSpline::fit(
            &[1.0, 3.0],
            &[2.0, 6.0],
            Some(&[1.0, 9.0]),
            Lambda::Fixed(0.5),
        )
        .unwrap();
        assert_eq!(s.lambda(), 0.5);
        assert!((s.eval(2.0) - 4.0).abs() < 1e-12);
        assert!((s.eval_derivative(2.5) - 2.0).abs() < 1e-12);
        assert_eq!(s.eval(0.0), 2.0);
        assert_eq!(s.eval(4.0), 6.0);
        assert_eq!(s.eval_derivative(4.0), 0.0);
        assert_eq!(s.edf(), 2.0);
    }

    #[test]
    fn three_points_smooth_towards_their_line() {
        let t = [0.0, 1.0, 2.0];
        let y = [0.0, 3.0, 0.0];
        let light = SmoothingSpline::fit(&t, &y, None, Lambda::Fixed(1e-4)).unwrap();
        let heavy = SmoothingSpline::fit(&t, &y, None, Lambda::Fixed(1e4)).unwrap();
        assert!((light.eval(1.0) - 3.0).abs() < 1e-2);
        assert!(
            (heavy.eval(1.0) - 1.0).abs() < 1e-2,
            "line through (0,0),(1,3),(2,0) is y = 1"
        );
        let gcv = SmoothingSpline::fit(&t, &y, None, Lambda::Gcv).unwrap();
        assert!(gcv.lambda().is_finite() && gcv.lambda() > 0.0);
    }

    #[test]
    fn outside_the_data_the_end_values_are_held() {
        let mut rng = Rng::new(3);
        let t = times(&mut rng, 20, 1.0);
        let y = noisy_sine(&mut rng, &t, 3.0);
        let s = SmoothingSpline::fit(&t, &y, None, Lambda::Gcv).unwrap();
        let (first, last) = (s.eval(t[0]), s.eval(t[19]));
        assert_eq!(s.eval(t[0] - 5.0), first);
        assert_eq!(s.eval(f64::NEG_INFINITY), first);
        assert!((s.eval(t[19] + 1e-9) - last).abs() < 1e-6);
        assert_eq!(s.eval(t[19] + 5.0), s.fitted()[19]);
        assert_eq!(s.eval_derivative(t[0] - 1e-9), 0.0);
        assert_eq!(s.eval_derivative(t[19] + 1e-9), 0.0);
        assert!(s.eval(f64::NAN).is_nan());
        assert!((last - s.fitted()[19]).abs() < 1e-9 * range(&y));
    }

    #[test]
    fn derivative_matches_finite_differences() {
        let mut rng = Rng::new(4);
        let t = times(&mut rng, 40, 0.0);
        let y = noisy_sine(&mut rng, &t, 5.0);
        let s = SmoothingSpline::fit(&t, &y, None, Lambda::Fixed(1e-4)).unwrap();
        let e = 1e-6;
        for i in 0..200 {
            let x = t[0] + 0.01 + (t[39] - t[0] - 0.02) * i as f64 / 199.0;
            let fd = (s.eval(x + e) - s.eval(x - e)) / (2.0 * e);
            assert!((fd - s.eval_derivative(x)).abs() < 1e-4 * 400.0, "at {x}");
        }
    }

    /// Weighted least-squares line through the data, evaluated at `t`.
    fn ls_line(t: &[f64], y: &[f64], w: &[f64]) -> impl Fn(f64) -> f64 {
        let sw: f64 = w.iter().sum();
        let tm = t.iter().zip(w).map(|(t, w)| t * w).sum::<f64>() / sw;
        let ym = y.iter().zip(w).map(|(y, w)| y * w).sum::<f64>() / sw;
        let stt: f64 = t.iter().zip(w).map(|(t, w)| w * (t - tm) * (t - tm)).sum();
        let sty: f64 = t
            .iter()
            .zip(y)
            .zip(w)
            .map(|((t, y), w)| w * (t - tm) * (y - ym))
            .sum();
        let slope = sty / stt;
        move |x| ym + slope * (x - tm)
    }

    #[test]
    fn huge_lambda_gives_the_least_squares_line_and_tiny_interpolates() {
        let mut rng = Rng::new(5);
        let t = times(&mut rng, 50, 3.0);
        let y = noisy_sine(&mut rng, &t, 10.0);
        let w: Vec<f64> = (0..50).map(|_| rng.range(0.5, 2.0)).collect();
        let line = ls_line(&t, &y, &w);
        let s = SmoothingSpline::fit(&t, &y, Some(&w), Lambda::Fixed(1e12)).unwrap();
        for (&ti, &f) in t.iter().zip(s.fitted()) {
            assert!((f - line(ti)).abs() < 1e-6 * range(&y));
        }
        assert!((s.edf() - 2.0).abs() < 1e-6);
        let s = SmoothingSpline::fit(&t, &y, Some(&w), Lambda::Fixed(1e-14)).unwrap();
        for (yi, f) in y.iter().zip(s.fitted()) {
            assert!((f - yi).abs() < 1e-6 * range(&y));
        }
        assert!((s.edf() - 50.0).abs() < 1e-3);
    }

    #[test]
    fn gcv_search_range_spans_interpolation_to_line() {
        let mut rng = Rng::new(6);
        for n in [3, 5, 15, 60, 300] {
            let t = times(&mut rng, n, 0.0);
            let w: Vec<f64> = (0..n).map(|_| rng.range(0.3, 3.0)).collect();
            let mut ws = SplineWorkspace::new();
            ws.setup(&t, Some(&w));
            ws.set_rhs(0, &t);
            let l0 = ws.lambda_scale();
            let lo = ws
                .trial(l0 * 10f64.powf(-GCV_DECADES_BELOW), 1)
                .unwrap()
                .edf;
            let hi_s = 4.0 * (n as f64).log10() + GCV_DECADES_ABOVE;
            let hi = ws.trial(l0 * 10f64.powf(hi_s), 1).unwrap().edf;
            assert!(
                lo > n as f64 - 0.01 * (n as f64 - 2.0),
                "n={n}: edf at low end {lo}"
            );
            assert!(
                hi < 2.0 + 0.01 * (n as f64 - 2.0),
                "n={n}: edf at high end {hi}"
            );
        }
    }

    #[test]
    fn gcv_finds_the_minimum_and_denoises() {
        let mut rng = Rng::new(7);
        let t = times(&mut rng, 120, 0.0);
        let truth: Vec<f64> = t.iter().map(|&t| 100.0 * (4.0 * t).sin()).collect();
        let y: Vec<f64> = truth.iter().map(|v| v + 8.0 * rng.normal()).collect();
        let s = SmoothingSpline::fit(&t, &y, None, Lambda::Gcv).unwrap();
        let v = s.gcv_score().unwrap();
        for f in [0.8, 1.25, 0.1, 10.0] {
            let other = SmoothingSpline::fit(&t, &y, None, Lambda::Fixed(s.lambda() * f)).unwrap();
            assert!(
                other.gcv_score().unwrap() >= v * (1.0 - 1e-9),
                "×{f} scores lower"
            );
        }
        let err = |f: &[f64]| {
            f.iter()
                .zip(&truth)
                .map(|(a, b)| (a - b).powi(2))
                .sum::<f64>()
                / 120.0
        };
        assert!(
            err(s.fitted()) < 0.5 * err(&y),
            "smoothing should at least halve the mean squared error"
        );
        assert!(s.edf() > 3.0 && s.edf() < 40.0, "edf {}", s.edf());
    }

    #[test]
    fn gcv_choice_is_invariant_to_units_of_time_and_weight() {
        let mut rng = Rng::new(8);
        let t = times(&mut rng, 60, 0.0);
        let y = noisy_sine(&mut rng, &t, 6.0);
        let a = SmoothingSpline::fit(&t, &y, None, Lambda::Gcv).unwrap();
        let t_ms: Vec<f64> = t.iter().map(|t| 1000.0 * t).collect();
        let w = vec![4.0; 60];
        let b = SmoothingSpline::fit(&t_ms, &y, Some(&w), Lambda::Gcv).unwrap();
        // λ carries weight × time³: 4 × 1000³.
        assert!((b.lambda() / (a.lambda() * 4e9) - 1.0).abs() < 1e-6);
        for (fa, fb) in a.fitted().iter().zip(b.fitted()) {
            assert!((fa - fb).abs() < 1e-8 * range(&y));
        }
    }

    #[test]
    fn path_spline_shares_lambda_and_minimises_the_joint_score() {
        let mut rng = Rng::new(9);
        let t = times(&mut rng, 80, 0.0);
        let x: Vec<f64> = t
            .iter()
            .map(|&t| 320.0 + 200.0 * (3.0 * t).sin() + 4.0 * rng.normal())
            .collect();
        let y: Vec<f64> = t
            .iter()
            .map(|&t| 240.0 + 80.0 * (9.0 * t).sin() + 4.0 * rng.normal())
            .collect();
        let p = PathSpline::fit(&t, &x, &y, Lambda::Gcv).unwrap();
        assert_eq!(p.x.lambda(), p.y.lambda());
        let v = p.x.gcv_score().unwrap();
        for f in [0.9, 1.1] {
            let q = PathSpline::fit(&t, &x, &y, Lambda::Fixed(p.lambda() * f)).unwrap();
            assert!(q.x.gcv_score().unwrap() >= v * (1.0 - 1e-9));
        }
        // With a fixed λ it is just two independent fits.
        let q = PathSpline::fit(&t, &x, &y, Lambda::Fixed(1e-3)).unwrap();
        let sx = SmoothingSpline::fit(&t, &x, None, Lambda::Fixed(1e-3)).unwrap();
        let sy = SmoothingSpline::fit(&t, &y, None, Lambda::Fixed(1e-3)).unwrap();
        assert_eq!(q.x.fitted(), sx.fitted());
        assert_eq!(q.y.fitted(), sy.fitted());
        assert_eq!(q.eval(0.5), (sx.eval(0.5), sy.eval(0.5)));
        assert_eq!(
            q.eval_derivative(0.5),
            (sx.eval_derivative(0.5), sy.eval_derivative(0.5))
        );
        // The joint score is the x and y numerators over one denominator.
        let joint = q.x.gcv_score().unwrap();
        assert!((joint - (sx.gcv_score().unwrap() + sy.gcv_score().unwrap())).abs() < 1e-9 * joint);
    }

    #[test]
    fn refit_reuses_buffers_and_keeps_state_on_error() {
        let mut rng = Rng::new(10);
        let t = times(&mut rng, 40, 0.0);
        let y = noisy_sine(&mut rng, &t, 5.0);
        let mut ws = SplineWorkspace::new();
        let mut s = SmoothingSpline::fit_with(&mut ws, &t, &y, None, Lambda::Gcv).unwrap();
        let fresh = SmoothingSpline::fit(&t[..25], &y[..25], None, Lambda::Gcv).unwrap();
        let cap = s.knots.capacity();
        s.refit(&mut ws, &t[..25], &y[..25], None, Lambda::Gcv)
            .unwrap();
        assert_eq!(s, fresh);
        assert_eq!(s.knots.capacity(), cap);
        let before = s.clone();
        assert!(s.refit(&mut ws, &t, &y[..3], None, Lambda::Gcv).is_err());
        assert_eq!(s, before);
        let mut p = PathSpline::unfitted();
        assert!(p.eval(0.5).0.is_nan(), "no data: no value");
        p.refit(&mut ws, &t, &y, &y, None, Lambda::Fixed(1e-3))
            .unwrap();
        p.refit(&mut ws, &t[..2], &y[..2], &y[..2], None, Lambda::Gcv)
            .unwrap();
        assert_eq!(p.knots().len(), 2);
    }

    // ---------- SciPy reference ----------

    const REFERENCE: &str = include_str!("../../../tests/reference/smoothing_spline_reference.txt");

    #[derive(Default)]
    struct Case {
        name: String,
        lam: Option<f64>,
        scipy_lam: Option<f64>,
        t: Vec<f64>,
        w: Option<Vec<f64>>,
        ys: Vec<Vec<f64>>,
        at: Vec<f64>,
        fs: Vec<Vec<f64>>,
    }

    fn parse_reference(text: &str) -> Vec<Case> {
        let mut cases = Vec::new();
        let mut case: Option<Case> = None;
        for line in text
            .lines()
            .filter(|l| !l.starts_with('#') && !l.trim().is_empty())
        {
            let (key, rest) = line.split_once(' ').unwrap_or((line, ""));
            let floats = || {
                rest.split_whitespace()
                    .map(|v| v.parse::<f64>().expect(v))
                    .collect::<Vec<_>>()
            };
            match key {
                "case" => {
                    case = Some(Case {
                        name: rest.to_string(),
                        ..Case::default()
                    })
                }
                "end" => cases.push(case.take().expect("end without case")),
                _ => {
                    let c = case.as_mut().expect("value outside a case");
                    match key {
                        "lam" => c.lam = (rest != "gcv").then(|| rest.parse().unwrap()),
                        "scipy_lam" => c.scipy_lam = Some(rest.parse().unwrap()),
                        "t" => c.t = floats(),
                        "w" => c.w = Some(floats()),
                        "y" => c.ys.push(floats()),
                        "at" => c.at = floats(),
                        "f" => c.fs.push(floats()),
                        other => panic!("unknown key {other}"),
                    }
                }
            }
        }
        cases
    }

    /// Fits a reference case, returning the curves evaluated at `at`.
    fn fit_case(c: &Case, lambda: Lambda) -> (f64, Option<f64>, Vec<Vec<f64>>) {
        match c.ys.as_slice() {
            [y] => {
                let s = SmoothingSpline::fit(&c.t, y, c.w.as_deref(), lambda).unwrap();
                (
                    s.lambda(),
                    s.gcv_score(),
                    vec![c.at.iter().map(|&a| s.eval(a)).collect()],
                )
            }
            [x, y] => {
                let mut ws = SplineWorkspace::new();
                let mut p = PathSpline::unfitted();
                p.refit(&mut ws, &c.t, x, y, c.w.as_deref(), lambda)
                    .unwrap();
                let (fx, fy) = c.at.iter().map(|&a| p.eval(a)).unzip();
                (p.lambda(), p.x.gcv_score(), vec![fx, fy])
            }
            _ => panic!("{}: 1 or 2 coordinates expected", c.name),
        }
    }

    #[test]
    fn matches_scipy_make_smoothing_spline() {
        let cases = parse_reference(REFERENCE);
        assert!(REFERENCE.contains("# scipy ") && REFERENCE.contains("# numpy "));
        assert!(cases.len() >= 10);
        for c in cases.iter().filter(|c| c.lam.is_some()) {
            let (_, _, fs) = fit_case(c, Lambda::Fixed(c.lam.unwrap()));
            for (coord, (got, want)) in fs.iter().zip(&c.fs).enumerate() {
                // Relative to the data's range: the values are pixels or
                // similar, where "1e-6 of the motion" is the meaningful scale
                // (pointwise relative error is meaningless near zero crossings).
                let scale = range(&c.ys[coord]);
                let worst = got
                    .iter()
                    .zip(want)
                    .map(|(g, w)| (g - w).abs())
                    .fold(0.0, f64::max)
                    / scale;
                // Measured: at most 2.1e-12 of the range (wave300_path
                // coordinate 1; `cargo test --release --lib matches_scipy
                // -- --nocapture` prints each).
                println!("{} coordinate {coord}: {worst:e} of the range", c.name);
                assert!(
                    worst <= 5e-12,
                    "{} coordinate {coord}: max error {worst:e} of the range",
                    c.name
                );
            }
        }
    }

    #[test]
    fn gcv_lambda_is_near_scipys() {
        let cases = parse_reference(REFERENCE);
        let c = cases.iter().find(|c| c.lam.is_none()).expect("a GCV case");
        let scipy_lam = c.scipy_lam.unwrap();
        let (ours, v_ours, fs) = fit_case(c, Lambda::Gcv);
        let (_, v_scipy, _) = fit_case(c, Lambda::Fixed(scipy_lam));
        // Not exact: SciPy runs bounded Brent on λ itself over (0, n) with an
        // absolute tolerance of 1e-5, we search log λ on a grid plus golden
        // section; the GCV curve is flat near its minimum, so the two
        // optimisers stop at slightly different λ with nearly equal scores.
        // (The case is unweighted, where SciPy's score is the same as ours.)
        assert!(
            (ours / scipy_lam).ln().abs() < 0.05f64.ln_1p(),
            "ours {ours} vs SciPy {scipy_lam}"
        );
        assert!(v_ours.unwrap() <= v_scipy.unwrap() * (1.0 + 1e-6));
        let scale = range(&c.ys[0]);
        let worst = fs[0]
            .iter()
            .zip(&c.fs[0])
            .map(|(g, w)| (g - w).abs())
            .fold(0.0, f64::max)
            / scale;
        assert!(worst < 1e-3, "curves differ by {worst:e} of the range");
    }

    // ---------- properties ----------

    /// Strictly increasing times with uneven steps, values, and weights.
    fn problem() -> impl Strategy<Value = (Vec<f64>, Vec<f64>, Vec<f64>)> {
        (3usize..40).prop_flat_map(|n| {
            (
                -10.0..10.0f64,
                prop::collection::vec(0.005..0.2f64, n - 1),
                prop::collection::vec(-100.0..100.0f64, n),
                prop::collection::vec(0.1..10.0f64, n),
            )
                .prop_map(|(t0, steps, y, w)| {
                    let mut t = vec![t0];
                    for s in steps {
                        let last = t[t.len() - 1];
                        t.push(last + s);
                    }
                    (t, y, w)
                })
        })
    }

    proptest! {
        #[test]
        fn huge_lambda_is_linear((t, y, w) in problem()) {
            let mut ws = SplineWorkspace::new();
            ws.setup(&t, Some(&w));
            // Far past the line limit λ₀·n⁴ of the GCV range.
            let lambda = ws.lambda_scale() * (t.len() as f64).powi(4) * 1e8;
            let s = SmoothingSpline::fit(&t, &y, Some(&w), Lambda::Fixed(lambda)).unwrap();
            let line = ls_line(&t, &y, &w);
            let scale = range(&y).max(1.0);
            for (&ti, &f) in t.iter().zip(s.fitted()) {
                prop_assert!((f - line(ti)).abs() < 1e-5 * scale, "{} vs {}", f, line(ti));
            }
            for i in 0..t.len() - 1 {
                let mid = 0.5 * (t[i] + t[i + 1]);
                prop_assert!((s.eval(mid) - line(mid)).abs() < 1e-5 * scale);
            }
        }

        #[test]
        fn residuals_are_orthogonal_to_lines((t, y, w) in problem(), log_lambda in -8.0..4.0f64) {
            let s = SmoothingSpline::fit(&t, &y, Some(&w), Lambda::Fixed(10f64.powf(log_lambda))).unwrap();
            // Σ w r and Σ w t r vanish: with W(y − g) = λQγ and Qᵀ·line = 0.
            // Centre t so the second sum tests the slope, not the offset.
            let tm = t.iter().sum::<f64>() / t.len() as f64;
            let (mut s0, mut s1, mut scale) = (0.0, 0.0, 0.0);
            for i in 0..t.len() {
                let r = y[i] - s.fitted()[i];
                s0 += w[i] * r;
                s1 += w[i] * (t[i] - tm) * r;
                scale += w[i] * (y[i].abs() + s.fitted()[i].abs()) * (1.0 + (t[i] - tm).abs());
            }
            prop_assert!(s0.abs() <= 1e-9 * scale, "Σ w r = {}", s0);
            prop_assert!(s1.abs() <= 1e-9 * scale, "Σ w t r = {}", s1);
        }

        #[test]
        fn eval_is_c2_across_knots((t, y, w) in problem(), log_lambda in -8.0..4.0f64) {
            let s = SmoothingSpline::fit(&t, &y, Some(&w), Lambda::Fixed(10f64.powf(log_lambda))).unwrap();
            let scale = range(&y).max(1.0);
            for i in 1..t.len() - 1 {
                // Both sides' polynomials evaluated at the shared knot.
                let (bl, cl, dl) = s.coefficients(i - 1);
                let (br, cr, _) = s.coefficients(i);
                let h = t[i] - t[i - 1];
                let left = s.fitted()[i - 1] + h * (bl + h * (cl + h * dl));
                prop_assert!((left - s.fitted()[i]).abs() < 1e-9 * scale);
                let slope_left = bl + h * (2.0 * cl + 3.0 * dl * h);
                prop_assert!((slope_left - br).abs() < 1e-7 * scale / h.min(1.0));
                let curv_left = 2.0 * cl + 6.0 * dl * h;
                prop_assert!((curv_left - 2.0 * cr).abs() < 1e-6 * scale / (h * h).min(1.0));
                // And eval itself just either side of the knot: the gap is no
                // more than the slope allows over the 2e between the points.
                let e = 1e-9 * (1.0 + t[i].abs());
                let slope = s.eval_derivative(t[i] - e).abs().max(s.eval_derivative(t[i] + e).abs());
                let jump = (s.eval(t[i] - e) - s.eval(t[i] + e)).abs();
                prop_assert!(jump <= 2.0 * e * slope * (1.0 + 1e-3) + 1e-9 * scale);
            }
        }
    }
}
