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
    #[inline]
    pub fn advance(&self, out: &mut Vect<D>, x: &Vect<D>, u: &Vect<D>, f_a: &Vect<D>) {
        out.gemv(1.0, &self.a, x, 0.0);
        out.gemv(1.0, &self.b, u, 1.0);
        out.gemv(1.0, &self.e, f_a, 1.0);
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
