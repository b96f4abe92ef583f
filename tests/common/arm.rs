//! The small skeleton of the recipe sandbox tests: a free-floating trunk with a left arm, named as
//! H-Anim names them, so recipes written for the humanoid's left hand run on it unchanged.

use glam::DVec3;
use primo::skeleton::{Dof, JointSpec, Skeleton};

pub fn trunk_and_left_arm() -> Skeleton {
    let rot3 = || vec![Dof::rot_x(None), Dof::rot_y(None), Dof::rot_z(None)];
    Skeleton::new(vec![
        JointSpec::root("humanoid_root").with_dofs(Dof::free_root()).with_mass(30.0, DVec3::ZERO),
        JointSpec::child("l_shoulder", "humanoid_root", DVec3::new(-0.2, 0.0, 0.5))
            .with_dofs(rot3())
            .with_mass(2.0, DVec3::new(0.0, 0.0, -0.15)),
        JointSpec::child("l_elbow", "l_shoulder", DVec3::new(0.0, 0.0, -0.3))
            .with_dofs(vec![Dof::rot_x(None)])
            .with_mass(1.5, DVec3::new(0.0, 0.0, -0.12)),
        JointSpec::child("l_wrist", "l_elbow", DVec3::new(0.0, 0.0, -0.25)).with_dofs(vec![Dof::rot_x(None)]),
    ])
    .expect("the test skeleton is valid")
}
