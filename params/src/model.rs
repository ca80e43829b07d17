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
    /// predictor (eq. 35) alike.
    ///
    /// The same products and sums in the same order as nalgebra's
    /// `out.gemv(1.0, A, x, 0.0); out.gemv(1.0, B, u, 1.0);
    /// out.gemv(1.0, E, f_a, 1.0)` (column by column,
    /// `y_i = alpha m_ij v_j + beta y_i`, the first column without
    /// `beta y_i` when beta is 0), so the same bits: the multiplications by
    /// alpha = beta = 1 are exact and left out (tested against the gemv
    /// form below).
    #[inline]
    pub fn advance(&self, out: &mut Vect<D>, x: &Vect<D>, u: &Vect<D>, f_a: &Vect<D>) {
        let n = self.d.value();
        let out = out.as_mut_slice();
        let (x, a) = (&x.as_slice()[..n], &self.a.as_slice()[..n * n]);
        let out = &mut out[..n];
        for (o, &a_i0) in out.iter_mut().zip(&a[..n]) {
            *o = a_i0 * x[0];
        }
        for (col, &x_j) in a.chunks_exact(n).zip(x).skip(1) {
            for (o, &a_ij) in out.iter_mut().zip(col) {
                *o += a_ij * x_j;
            }
        }
        for (m, v) in [(&self.b, u), (&self.e, f_a)] {
            let (m, v) = (&m.as_slice()[..n * n], &v.as_slice()[..n]);
            for (col, &v_j) in m.chunks_exact(n).zip(v) {
                for (o, &m_ij) in out.iter_mut().zip(col) {
                    *o += m_ij * v_j;
                }
            }
        }
    }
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
            let bits = |w: &Vect<D>| w.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&got), bits(&want), "D = {}", d.value());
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
