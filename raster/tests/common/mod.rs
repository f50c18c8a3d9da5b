//! What several test files share.

use glam::Vec3;
use raster::{Camera, FovAxis, Scene};

/// A frontal scene of `rig`: the camera 45 units in front of its bounds' centre, the light up,
/// left and in front.
pub fn scene_for(rig: &blendshape::Rig) -> Scene {
    let (lo, hi) = rig.bounds();
    let centre = (Vec3::from(lo) + Vec3::from(hi)) * 0.5;
    let mut scene =
        Scene::new(Camera::look_at(centre + Vec3::new(0.0, 0.0, 45.0), centre, Vec3::Y, 0.5, FovAxis::Y));
    scene.light.position = centre + Vec3::new(-20.0, 25.0, 30.0);
    scene
}
