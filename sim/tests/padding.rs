//! Padding is exact: the same scenario run at padded dimension 4, 8 and with
//! nalgebra's dynamic `Dyn` gives the same bits.

use ftc_params::{ParamMap, Scenario};
use ftc_sim::output::CsvRecorder;
use nalgebra::{Const, Dim, Dyn};

fn traj<D: Dim + Copy>(sc: &Scenario, d: D) -> String
where
    nalgebra::DefaultAllocator:
        nalgebra::allocator::Allocator<D, D> + nalgebra::allocator::Allocator<D>,
{
    let mut rec = CsvRecorder::new(&sc.dims);
    ftc_sim::run_all(sc, d, &mut rec);
    rec.trajectory
}

#[test]
fn padded_and_dynamic_dimensions_agree_bit_for_bit() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../params/general.yaml");
    let sc = Scenario::load(&path, &ParamMap::new()).unwrap();
    let t4 = traj(&sc, Const::<4>);
    assert_eq!(t4, traj(&sc, Const::<8>));
    assert_eq!(t4, traj(&sc, Dyn(3)));
    assert_eq!(t4, traj(&sc, Dyn(11)));
}
