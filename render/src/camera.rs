//! The pbrt-v4 perspective camera (with thin-lens depth of field): maps film positions
//! to world-space rays.

use crate::math::warp::concentric_disk;
use glam::{Mat4, UVec2, Vec2, Vec3};

/// A world-space ray. `dir` is unit length for camera rays; `t` is measured in units of
/// `dir`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Ray {
    /// Origin.
    pub o: Vec3,
    /// Direction.
    pub d: Vec3,
}

impl Ray {
    /// The point at parameter `t`.
    #[inline]
    pub fn at(&self, t: f32) -> Vec3 {
        self.o + self.d * t
    }
}

/// Where the camera is and how it was specified, kept so that the camera can be rebuilt
/// for another resolution (and stored in a prepared scene).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CameraSpec {
    /// Camera space to world space.
    pub world_from_camera: Mat4,
    /// The camera's parameters.
    pub params: CameraParams,
}

impl CameraSpec {
    /// The camera.
    pub fn camera(&self) -> PerspectiveCamera {
        PerspectiveCamera::new(self.world_from_camera, &self.params)
    }
}

/// A perspective camera as pbrt-v4 defines it: `fov` spans the shorter image axis,
/// camera space is left-handed (x right, y up, z forward) and raster y grows downwards.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct PerspectiveCamera {
    world_from_camera: Mat4,
    resolution: Vec2,
    screen_min: Vec2,
    screen_max: Vec2,
    tan_half_fov: f32,
    lens_radius: f32,
    focal_distance: f32,
}

/// Parameters of [`PerspectiveCamera::new`], as read from the scene file.
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct CameraParams {
    /// Full film resolution in pixels.
    pub resolution: UVec2,
    /// Field of view in degrees along the shorter axis.
    pub fov_degrees: f32,
    /// `screenwindow` override, as `[xmin, xmax, ymin, ymax]`.
    pub screen_window: Option<[f32; 4]>,
    /// `frameaspectratio` override.
    pub frame_aspect: Option<f32>,
    /// Thin-lens radius (0: pinhole).
    pub lens_radius: f32,
    /// Distance to the plane of focus.
    pub focal_distance: f32,
}

impl PerspectiveCamera {
    /// A camera placed by `world_from_camera`.
    pub fn new(world_from_camera: Mat4, p: &CameraParams) -> PerspectiveCamera {
        let res = p.resolution.as_vec2();
        let frame = p.frame_aspect.unwrap_or(res.x / res.y);
        let (smin, smax) = match p.screen_window {
            Some(w) => (Vec2::new(w[0], w[2]), Vec2::new(w[1], w[3])),
            None if frame > 1.0 => (Vec2::new(-frame, -1.0), Vec2::new(frame, 1.0)),
            None => (Vec2::new(-1.0, -1.0 / frame), Vec2::new(1.0, 1.0 / frame)),
        };
        PerspectiveCamera {
            world_from_camera,
            resolution: res,
            screen_min: smin,
            screen_max: smax,
            tan_half_fov: (p.fov_degrees.to_radians() * 0.5).tan(),
            lens_radius: p.lens_radius,
            focal_distance: p.focal_distance,
        }
    }

    /// The world-space ray through the continuous raster position `p_film` (pixel (x, y)
    /// covers [x, x+1) × [y, y+1)), using `u_lens` for the lens position.
    pub fn generate_ray(&self, p_film: Vec2, u_lens: Vec2) -> Ray {
        let t = p_film / self.resolution;
        let sx = self.screen_min.x + t.x * (self.screen_max.x - self.screen_min.x);
        let sy = self.screen_max.y - t.y * (self.screen_max.y - self.screen_min.y);
        let mut o = Vec3::ZERO;
        let mut d = Vec3::new(sx * self.tan_half_fov, sy * self.tan_half_fov, 1.0).normalize();
        if self.lens_radius > 0.0 {
            let p_lens = self.lens_radius * concentric_disk(u_lens);
            let ft = self.focal_distance / d.z;
            let p_focus = d * ft;
            o = Vec3::new(p_lens.x, p_lens.y, 0.0);
            d = (p_focus - o).normalize();
        }
        Ray {
            o: self.world_from_camera.transform_point3(o),
            d: self.world_from_camera.transform_vector3(d).normalize(),
        }
    }

    /// Camera position in world space.
    pub fn position(&self) -> Vec3 {
        self.world_from_camera.transform_point3(Vec3::ZERO)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::parse::look_at;

    fn cam(res: UVec2, fov: f32) -> PerspectiveCamera {
        let cfw = look_at(Vec3::ZERO, Vec3::new(0.0, 0.0, 1.0), Vec3::Y).unwrap();
        PerspectiveCamera::new(
            cfw.inverse(),
            &CameraParams {
                resolution: res,
                fov_degrees: fov,
                screen_window: None,
                frame_aspect: None,
                lens_radius: 0.0,
                focal_distance: 1e6,
            },
        )
    }

    #[test]
    fn fov_spans_the_shorter_axis() {
        let c = cam(UVec2::new(200, 100), 90.0);
        // Centre of the image looks straight ahead.
        let r = c.generate_ray(Vec2::new(100.0, 50.0), Vec2::ZERO);
        assert!((r.d - Vec3::Z).length() < 1e-6);
        // Top edge (shorter axis) is at 45 degrees.
        let top = c.generate_ray(Vec2::new(100.0, 0.0), Vec2::ZERO);
        assert!((top.d.y / top.d.z - 1.0).abs() < 1e-5, "{:?}", top.d);
        // Raster x grows along cross(up, dir), which for this LookAt (up = +y, looking
        // down +z) is world +x: pbrt's left-handed camera (a right-handed one would put
        // +x on the left).
        let right = c.generate_ray(Vec2::new(200.0, 50.0), Vec2::ZERO);
        assert!((right.d.x / right.d.z - 2.0).abs() < 1e-5, "{:?}", right.d);
    }

    #[test]
    fn thin_lens_rays_meet_at_the_focal_plane() {
        let cfw = look_at(Vec3::ZERO, Vec3::Z, Vec3::Y).unwrap();
        let c = PerspectiveCamera::new(
            cfw.inverse(),
            &CameraParams {
                resolution: UVec2::new(64, 64),
                fov_degrees: 40.0,
                screen_window: None,
                frame_aspect: None,
                lens_radius: 0.5,
                focal_distance: 10.0,
            },
        );
        let p = Vec2::new(20.0, 40.0);
        let a = c.generate_ray(p, Vec2::new(0.1, 0.9));
        let b = c.generate_ray(p, Vec2::new(0.8, 0.3));
        let fa = a.at((10.0 - a.o.z) / a.d.z);
        let fb = b.at((10.0 - b.o.z) / b.d.z);
        assert!((fa - fb).length() < 1e-4, "{fa} {fb}");
        assert!((a.o - b.o).length() > 0.1);
    }
}
