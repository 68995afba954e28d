//! Planar geometry shared by the map, the planner and the observation rasterizer:
//! poses, oriented rectangles and their tests.
//!
//! Frame: world x right, y up (REP-103 style), angles in radians counter-clockwise.

use serde::{Deserialize, Serialize};

/// A 2-D vector (metres unless said otherwise); the same type as rapier's
/// (glam's), so the physics takes it as it is.
pub type Vec2 = glam::Vec2;

/// A planar pose: position (m) and heading (rad) in the world frame.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize, Default)]
pub struct Pose2 {
    /// x position (m).
    pub x: f32,
    /// y position (m).
    pub y: f32,
    /// Heading (rad), counter-clockwise from +x.
    pub yaw: f32,
}

impl Pose2 {
    /// A pose from its parts.
    pub fn new(x: f32, y: f32, yaw: f32) -> Self {
        Self { x, y, yaw }
    }

    /// The position part.
    pub fn position(&self) -> Vec2 {
        Vec2::new(self.x, self.y)
    }

    /// Unit vector of the heading.
    pub fn heading(&self) -> Vec2 {
        Vec2::new(self.yaw.cos(), self.yaw.sin())
    }

    /// A point given in this pose's local frame, expressed in the world frame.
    pub fn transform_point(&self, local: Vec2) -> Vec2 {
        self.position() + rotate(local, self.yaw)
    }
}

/// Rotates `v` by `angle` radians counter-clockwise.
pub fn rotate(v: Vec2, angle: f32) -> Vec2 {
    let (s, c) = angle.sin_cos();
    Vec2::new(c * v.x - s * v.y, s * v.x + c * v.y)
}

/// Wraps an angle to (-π, π].
pub fn wrap_angle(a: f32) -> f32 {
    let mut a = a % std::f32::consts::TAU;
    if a > std::f32::consts::PI {
        a -= std::f32::consts::TAU;
    } else if a <= -std::f32::consts::PI {
        a += std::f32::consts::TAU;
    }
    a
}

/// An oriented rectangle: centre pose and full side lengths.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Rect {
    /// Centre and orientation; the rectangle's local x runs along `length`.
    pub pose: Pose2,
    /// Side length along the local x axis (m).
    pub length: f32,
    /// Side length along the local y axis (m).
    pub width: f32,
}

impl Rect {
    /// A rectangle from its centre pose and side lengths.
    pub fn new(pose: Pose2, length: f32, width: f32) -> Self {
        Self { pose, length, width }
    }

    /// Half extents (m) along the local axes.
    pub fn half_extents(&self) -> Vec2 {
        Vec2::new(self.length * 0.5, self.width * 0.5)
    }

    /// Radius of the circle around the centre that contains the rectangle.
    pub fn bounding_radius(&self) -> f32 {
        self.half_extents().length()
    }

    /// The four corners in the world frame, counter-clockwise.
    pub fn corners(&self) -> [Vec2; 4] {
        let h = self.half_extents();
        [
            self.pose.transform_point(Vec2::new(h.x, h.y)),
            self.pose.transform_point(Vec2::new(-h.x, h.y)),
            self.pose.transform_point(Vec2::new(-h.x, -h.y)),
            self.pose.transform_point(Vec2::new(h.x, -h.y)),
        ]
    }

    /// The same rectangle grown by `margin` on every side.
    pub fn inflated(&self, margin: f32) -> Rect {
        Rect::new(self.pose, self.length + 2.0 * margin, self.width + 2.0 * margin)
    }

    /// Distance from `p` to the rectangle (0 inside).
    pub fn distance_to_point(&self, p: Vec2) -> f32 {
        self.distance_from()(p)
    }

    /// [`Self::distance_to_point`] as a function of the point, its rotation
    /// worked out once for the many points of a distance field.
    pub fn distance_from(&self) -> impl Fn(Vec2) -> f32 {
        let (s, c) = (-self.pose.yaw).sin_cos();
        let (centre, h) = (self.pose.position(), self.half_extents());
        move |p| {
            let v = p - centre;
            let local = Vec2::new(c * v.x - s * v.y, s * v.x + c * v.y);
            let dx = (local.x.abs() - h.x).max(0.0);
            let dy = (local.y.abs() - h.y).max(0.0);
            (dx * dx + dy * dy).sqrt()
        }
    }

    /// Whether `p` lies inside or on the boundary.
    pub fn contains(&self, p: Vec2) -> bool {
        let local = rotate(p - self.pose.position(), -self.pose.yaw);
        let h = self.half_extents();
        local.x.abs() <= h.x && local.y.abs() <= h.y
    }

    /// Whether two rectangles overlap (separating-axis test; touching counts).
    pub fn overlaps(&self, other: &Rect) -> bool {
        let d = other.pose.position() - self.pose.position();
        let r = self.bounding_radius() + other.bounding_radius();
        if d.length_squared() > r * r {
            return false;
        }
        let a = self.corners();
        let b = other.corners();
        let axes = [
            self.pose.heading(),
            rotate(self.pose.heading(), std::f32::consts::FRAC_PI_2),
            other.pose.heading(),
            rotate(other.pose.heading(), std::f32::consts::FRAC_PI_2),
        ];
        axes.iter().all(|axis| {
            let (amin, amax) = project(&a, *axis);
            let (bmin, bmax) = project(&b, *axis);
            amax >= bmin && bmax >= amin
        })
    }
}

fn project(points: &[Vec2; 4], axis: Vec2) -> (f32, f32) {
    points.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
        let v = p.dot(axis);
        (lo.min(v), hi.max(v))
    })
}

/// Distance from `p` to the segment `a`–`b`, and the segment parameter in [0, 1]
/// of the closest point.
pub fn point_segment_distance(p: Vec2, a: Vec2, b: Vec2) -> (f32, f32) {
    let ab = b - a;
    let len2 = ab.length_squared();
    let t = if len2 > 0.0 {
        ((p - a).dot(ab) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((a + ab * t - p).length(), t)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotated_rect_overlap_and_contains() {
        let a = Rect::new(Pose2::new(0.0, 0.0, 0.0), 1.0, 1.0);
        let b = Rect::new(Pose2::new(1.2, 0.0, std::f32::consts::FRAC_PI_4), 1.0, 1.0);
        // b's corner reaches 1.2 - 0.707 = 0.49 < 0.5: overlap.
        assert!(a.overlaps(&b));
        let c = Rect::new(Pose2::new(1.3, 0.0, 0.0), 1.0, 1.0);
        assert!(!a.overlaps(&c));
        assert!(a.contains(Vec2::new(0.5, 0.5)));
        assert!(!a.contains(Vec2::new(0.51, 0.0)));
        assert!((a.distance_to_point(Vec2::new(1.5, 0.0)) - 1.0).abs() < 1e-6);
    }

    #[test]
    fn wrap_angle_range() {
        assert!((wrap_angle(3.0 * std::f32::consts::PI) - std::f32::consts::PI).abs() < 1e-5);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-6);
    }
}
