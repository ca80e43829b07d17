//! The model as the step loop sees it: every matrix padded with zeros to one
//! square dimension `D` (the largest of n, m, p, qa, qs, rounded up to 2, 4
//! or 8; larger systems use nalgebra's dynamic `Dyn`).
//!
//! Why: with one compile-time dimension the cores are monomorphised and
//! unrolled (the benchmark's 2-state systems run on 2 x 2 stack matrices),
//! and the code still handles any size. Padding is exact: padded rows and
//! columns are zero, so padded vector entries stay zero and every real
//! entry is computed from the same products in the same order.

use nalgebra::allocator::Allocator;
use nalgebra::{Const, DMatrix, DVector, DefaultAllocator, Dim, Dyn, OMatrix, OVector};

use crate::scenario::{Dims, Scenario};

/// A state-sized (padded) vector.
pub type Vect<D> = OVector<f64, D>;
/// A padded square matrix.
pub type Mat<D> = OMatrix<f64, D, D>;

/// Zero-padded copy of `m` as a D x D matrix.
pub fn pad<D: Dim>(m: &DMatrix<f64>, d: D) -> Mat<D>
where
    DefaultAllocator: Allocator<D, D>,
{
    let mut out = Mat::<D>::zeros_generic(d, d);
    out.view_mut((0, 0), (m.nrows(), m.ncols())).copy_from(m);
    out
}

/// Zero-padded copy of `v` as a D vector.
pub fn pad_vec<D: Dim>(v: &DVector<f64>, d: D) -> Vect<D>
where
    DefaultAllocator: Allocator<D>,
{
    let mut out = Vect::<D>::zeros_generic(d, Const::<1>);
    out.rows_mut(0, v.len()).copy_from(v);
    out
}

/// The padded matrices of one scenario.
#[derive(Debug, Clone)]
pub struct Model<D: Dim>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub dims: Dims,
    pub d: D,
    pub a: Mat<D>,
    pub b: Mat<D>,
    pub c_mat: Mat<D>,
    pub e: Mat<D>,
    pub f: Mat<D>,
    pub k_gain: Mat<D>,
    pub l_obs: Mat<D>,
    pub h_gain: Mat<D>,
    pub m1: Mat<D>,
    pub m2: Mat<D>,
    /// M1 C, used by eq. (6).
    pub m1_c: Mat<D>,
    /// B^+ E.
    pub b_pinv_e: Mat<D>,
    pub tau_bar: usize,
}

impl<D: Dim + Copy> Model<D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    pub fn new(sc: &Scenario, d: D) -> Model<D> {
        assert!(
            d.value() >= sc.dims.max_dim(),
            "padding dimension too small"
        );
        Model {
            dims: sc.dims,
            d,
            a: pad(&sc.a, d),
            b: pad(&sc.b, d),
            c_mat: pad(&sc.c_mat, d),
            e: pad(&sc.e, d),
            f: pad(&sc.f, d),
            k_gain: pad(&sc.k_gain, d),
            l_obs: pad(&sc.l_obs, d),
            h_gain: pad(&sc.h_gain, d),
            m1: pad(&sc.m1, d),
            m2: pad(&sc.m2, d),
            m1_c: pad(&(&sc.m1 * &sc.c_mat), d),
            b_pinv_e: pad(&sc.b_pinv_e, d),
            tau_bar: sc.network.tau_bar as usize,
        }
    }

    /// A zero vector (allocates for `Dyn`: set-up only, never per step).
    pub fn zeros(&self) -> Vect<D> {
        Vect::<D>::zeros_generic(self.d, Const::<1>)
    }

    /// `out = A x + B u + E f_a`: the plant (eq. 3) and the nominal
    /// predictor (eq. 35) alike, as `out.gemv(1.0, A, x, 0.0);
    /// out.gemv(1.0, B, u, 1.0); out.gemv(1.0, E, f_a, 1.0)` (the same
    /// bits: [`mat_vec`]).
    #[inline]
    pub fn advance(&self, out: &mut Vect<D>, x: &Vect<D>, u: &Vect<D>, f_a: &Vect<D>) {
        let out = out.as_mut_slice();
        mat_vec(out, self.a.as_slice(), x.as_slice());
        mat_vec_add(out, self.b.as_slice(), u.as_slice());
        mat_vec_add(out, self.e.as_slice(), f_a.as_slice());
    }
}

/// `out = M v` for a column-major n x n `M` (n = `out.len()`), with the
/// products and sums of nalgebra's `out.gemv(alpha, M0, v, 0.0)` in its
/// order when `M` holds `alpha * M0` element by element (column by column,
/// `y_i = (alpha m_ij) v_j + beta y_i`, the first column without `beta
/// y_i`): the same bits, since beta = 1 multiplies exactly. For alpha = 1,
/// M = M0 (the multiplication is exact too). About half the work of the
/// generic gemv in the step loop (tested against it below).
#[inline(always)]
pub fn mat_vec(out: &mut [f64], m: &[f64], v: &[f64]) {
    let n = out.len();
    let (m, v) = (&m[..n * n], &v[..n]);
    for (o, &m_i0) in out.iter_mut().zip(&m[..n]) {
        *o = m_i0 * v[0];
    }
    for (col, &v_j) in m.chunks_exact(n).zip(v).skip(1) {
        for (o, &m_ij) in out.iter_mut().zip(col) {
            *o += m_ij * v_j;
        }
    }
}

/// `out += M v`, as `out.gemv(alpha, M0, v, 1.0)` with `M = alpha * M0`
/// (see [`mat_vec`]): the same bits.
#[inline(always)]
pub fn mat_vec_add(out: &mut [f64], m: &[f64], v: &[f64]) {
    let n = out.len();
    let (m, v) = (&m[..n * n], &v[..n]);
    for (col, &v_j) in m.chunks_exact(n).zip(v) {
        for (o, &m_ij) in out.iter_mut().zip(col) {
            *o += m_ij * v_j;
        }
    }
}

/// `alpha * M`, element by element: what [`mat_vec`] takes for nalgebra's
/// `gemv(alpha, M, ..)`.
pub fn scaled<D: Dim>(alpha: f64, m: &Mat<D>) -> Mat<D>
where
    DefaultAllocator: Allocator<D, D>,
{
    m.map(|x| alpha * x)
}

/// Something to run at the padded dimension chosen for a scenario.
pub trait DimVisitor {
    type Output;
    fn visit<D: Dim + Copy + Send + Sync + 'static>(self, d: D) -> Self::Output
    where
        DefaultAllocator: Allocator<D, D> + Allocator<D>;
}

/// The padded dimension used for systems whose largest dimension is `max_dim`.
pub fn padded_dim(max_dim: usize) -> usize {
    match max_dim {
        0..=2 => 2,
        3..=4 => 4,
        5..=8 => 8,
        n => n,
    }
}

/// Runs `v` at the padded dimension for `max_dim`.
pub fn dispatch<V: DimVisitor>(max_dim: usize, v: V) -> V::Output {
    match padded_dim(max_dim) {
        2 => v.visit(Const::<2>),
        4 => v.visit(Const::<4>),
        8 => v.visit(Const::<8>),
        n => v.visit(Dyn(n)),
    }
}

/// Copies `src` into the first entries of the padded `dst`, zeroing the rest.
#[inline]
pub fn load<D: Dim>(dst: &mut Vect<D>, src: &[f64])
where
    DefaultAllocator: Allocator<D>,
{
    dst.fill(0.0);
    dst.as_mut_slice()[..src.len()].copy_from_slice(src);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;
    use crate::testing::paper;
    use nalgebra::{Dyn, U4, U8};

    /// The bits of each value, every NaN as one (a NaN's sign and payload
    /// are not kept by the compiler's reordering of a sum, nor printed).
    fn bits<D: Dim>(w: &Vect<D>) -> Vec<u64>
    where
        DefaultAllocator: Allocator<D>,
    {
        w.iter()
            .map(|x| {
                if x.is_nan() {
                    f64::NAN.to_bits()
                } else {
                    x.to_bits()
                }
            })
            .collect()
    }

    /// A value of every kind the loop can meet: ordinary, tiny, huge,
    /// negative zero, subnormal, and (rarely) infinite or NaN.
    fn value(r: &mut Rng) -> f64 {
        let u = r.uniform();
        match (r.uniform() * 40.0) as u32 {
            0 => -0.0,
            1 => 0.0,
            2 => f64::MIN_POSITIVE * u,
            3 => 1e300 * (u - 0.5),
            4 => f64::INFINITY,
            5 => f64::NAN,
            6..=12 => 1e-9 * (u - 0.5),
            _ => 20.0 * (u - 0.5),
        }
    }

    fn random_model<D: Dim + Copy>(sc: &Scenario, d: D, r: &mut Rng) -> Model<D>
    where
        DefaultAllocator: Allocator<D, D> + Allocator<D>,
    {
        let mut m = Model::new(sc, d);
        for mat in [&mut m.a, &mut m.b, &mut m.e] {
            *mat = Mat::<D>::from_fn_generic(d, d, |_, _| value(r));
        }
        m
    }

    /// `advance` gives the bits of the three gemv it stands for, on random
    /// systems of every padded size, special values included.
    fn same_bits_as_gemv<D: Dim + Copy>(d: D, seed: u64)
    where
        DefaultAllocator: Allocator<D, D> + Allocator<D>,
    {
        let mut r = Rng::new(seed);
        let (sc, _) = paper();
        for _ in 0..200 {
            let m = random_model(&sc, d, &mut r);
            let v = |r: &mut Rng| Vect::<D>::from_fn_generic(d, Const::<1>, |_, _| value(r));
            let (x, u, f) = (v(&mut r), v(&mut r), v(&mut r));
            let mut want = m.zeros();
            want.gemv(1.0, &m.a, &x, 0.0);
            want.gemv(1.0, &m.b, &u, 1.0);
            want.gemv(1.0, &m.e, &f, 1.0);
            let mut got = v(&mut r);
            m.advance(&mut got, &x, &u, &f);
            assert_eq!(bits(&got), bits(&want), "D = {}", d.value());
        }
    }

    /// `mat_vec` / `mat_vec_add` on `scaled(alpha, M)` give the bits of
    /// nalgebra's gemv with alpha, for the alphas the loop uses.
    fn kernels_as_gemv<D: Dim + Copy>(d: D, seed: u64)
    where
        DefaultAllocator: Allocator<D, D> + Allocator<D>,
    {
        let mut r = Rng::new(seed);
        for _ in 0..200 {
            let m = Mat::<D>::from_fn_generic(d, d, |_, _| value(&mut r));
            let v = |r: &mut Rng| Vect::<D>::from_fn_generic(d, Const::<1>, |_, _| value(r));
            let (x, y0) = (v(&mut r), v(&mut r));
            for alpha in [1.0, -1.0, -0.3 - r.uniform(), value(&mut r)] {
                let ms = scaled(alpha, &m);
                let mut want = y0.clone();
                want.gemv(alpha, &m, &x, 0.0);
                let mut got = v(&mut r);
                mat_vec(got.as_mut_slice(), ms.as_slice(), x.as_slice());
                assert_eq!(bits(&got), bits(&want), "mat_vec, D = {}", d.value());
                let mut want = y0.clone();
                want.gemv(alpha, &m, &x, 1.0);
                let mut got = y0.clone();
                mat_vec_add(got.as_mut_slice(), ms.as_slice(), x.as_slice());
                assert_eq!(bits(&got), bits(&want), "mat_vec_add, D = {}", d.value());
            }
        }
    }

    #[test]
    fn kernels_are_gemv_bit_for_bit() {
        kernels_as_gemv(Const::<2>, 7);
        kernels_as_gemv(U4, 8);
        kernels_as_gemv(U8, 9);
        for (n, seed) in [(3, 10), (11, 11)] {
            kernels_as_gemv(Dyn(n), seed);
        }
    }

    #[test]
    fn advance_is_the_gemv_form_bit_for_bit() {
        same_bits_as_gemv(Const::<2>, 1);
        same_bits_as_gemv(U4, 2);
        same_bits_as_gemv(U8, 3);
        for (n, seed) in [(2, 4), (9, 5), (13, 6)] {
            same_bits_as_gemv(Dyn(n), seed);
        }
    }
}
