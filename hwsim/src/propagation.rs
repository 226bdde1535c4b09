//! Propagation: which paths a scene offers the array, seen from the sensor's pose, with their
//! complex amplitudes. [`crate::channel`] evaluates them per element pair and subcarrier.
//!
//! Everything here is in the sensor frame of one pose (x right, y boresight, z up, the array
//! around the origin): world surfaces and scatterers are moved into it; `[[layer]]` sheets are in
//! it already.
//!
//! Paths, for Tx element p_t and Rx element p_r:
//! - **Point-like scatterers** (points, spheres, corner reflectors) at their phase centre C: the
//!   bistatic radar equation `sqrt(G_t G_r lambda^2 sigma / ((4 pi)^3 d_t^2 d_r^2))`, delay
//!   (d_t + d_r) / c, sigma toward the array (see [`crate::scene::PointLike`]).
//! - **Specular surfaces** (image method, first order): p_r mirrored across the plane,
//!   `sqrt(G_t G_r) lambda / (4 pi d) R(theta)` with R the surface's complex reflection
//!   coefficient at the incidence angle of that pair's specular point (P.2040 slab physics for a
//!   material, `-|Gamma|` for an explicit `reflection_loss_db`). Present when both elements are
//!   on the same side, the specular point is in front of the sensor (y > 0) and inside the extent.
//! - **Target–surface ghosts** for every point-like scatterer C and surface W whose specular point
//!   lies inside W: Tx -> W -> C -> Rx and Tx -> C -> W -> Rx (path |p_t - C'| + |C - p_r| and its
//!   mirror, C' the image of C across W: they appear at (R + R_image) / 2) with one factor R, and
//!   Tx -> W -> C -> W -> Rx (the image C' itself, at R_image) with R^2. A ghost leg is a
//!   radar-equation leg to the image; its RCS is the geometric mean of the scatterer's RCS toward
//!   its two legs (exact for spheres and points).
//! - **Diffuse clutter**: on every finite world surface with roughness S > 0, one random-phase
//!   point scatterer per cell of a grid of `clutter.spacing_m` (uniformly jittered inside the cell,
//!   phase uniform), sampled in the world frame (so it stays put while the sensor moves) from
//!   ChaCha8(seed, stream "CLUT"), with `sigma = sigma0 A`, `sigma0 = 4 S^2 |R(theta)|^2 cos^2 theta`,
//!   A the cell area and theta the incidence angle from the array.
//! - **Occlusion and transmission**: every leg between the array, a scatterer and a specular point
//!   is multiplied by the insertion transmission coefficient of each surface it crosses (0 for
//!   metal, explicit `reflection_loss_db` surfaces and thick walls: they occlude; a thin sheet
//!   attenuates). Legs are traced from the array centre (the array is 2 cm across); spheres and
//!   corner reflectors do not occlude.
//!
//! Every free-space path is also attenuated by the oxygen absorption of its length
//! ([`RfParams::path_amplitude_factor`]).
//!
//! Polarisation: the elements are taken as linearly polarised along the sensor's z (vertical);
//! each reflection or transmission mixes the TE and TM coefficients by the power of that field in
//! each (see [`crate::materials::Material::slab_mixed`]). Material responses are evaluated at the
//! carrier (the 1.08 GHz band is 1.8 % of it).

use nalgebra::{Rotation3, Vector3};
use num_complex::Complex64;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::materials::SlabResponse;
use crate::rf::RfParams;
use crate::scene::{PointLike, Scene, Surface, SurfaceFrame, SurfaceOptics};

/// ChaCha stream of the clutter positions and phases.
pub(crate) const CLUTTER_STREAM: u64 = 0x434C_5554; // "CLUT"

/// Polarisation of every element, sensor frame (unconfirmed for the Sivers array: vertical).
pub const ELEMENT_POLARISATION: Vector3<f64> = Vector3::new(0.0, 0.0, 1.0);

/// A factorised path: the Tx leg runs from the Tx element to `tx_point`, the Rx leg from
/// `rx_point` to the Rx element, and
/// `H = kappa sqrt(G_t) / d_t sqrt(G_r) / d_r exp(-j 2 pi f (d_t + d_r) / c)`, the gains toward the
/// two points. A point scatterer has tx_point = rx_point = C and
/// `kappa = sqrt(sigma lambda^2 / (4 pi)^3)` (times transmissions and reflections).
#[derive(Debug, Clone, Copy)]
pub(crate) struct PointSource {
    pub tx_point: Vector3<f64>,
    pub rx_point: Vector3<f64>,
    pub kappa: Complex64,
}

/// One path of one pair: `coefficient * exp(-j 2 pi (fc + f) delay_s)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct PairPath {
    pub coefficient: Complex64,
    pub delay_s: f64,
}

/// A clutter scatterer of a surface, world frame.
#[derive(Debug, Clone, Copy)]
struct ClutterSample {
    position: Vector3<f64>,
    surface: usize,
    area_m2: f64,
    phase_rad: f64,
}

/// The scene in the sensor frame of one pose, with what every pair needs precomputed.
pub(crate) struct SensorView {
    surfaces: Vec<Surface>,
    frequency_hz: f64,
    wavelength_m: f64,
    /// Two-way transmission of each surface's own specular path from the array centre.
    specular_transmission: Vec<Complex64>,
    /// Point scatterers, ghosts and clutter.
    pub sources: Vec<PointSource>,
    /// How many of `sources` are diffuse clutter.
    pub clutter_sources: usize,
}

impl SensorView {
    pub fn new(scene: &Scene, array_centre: Vector3<f64>, frequency_hz: f64, seed: u64) -> SensorView {
        let wavelength_m = rascene_proto::SPEED_OF_LIGHT_M_S / frequency_hz;
        let pose = scene.sensor_pose();
        // world -> sensor: p_s = R^T (p_w - t).
        let rotation: Rotation3<f64> = pose.orientation.inverse().to_rotation_matrix();
        let translation = -(rotation * pose.position_m);
        let world_surfaces = scene.surfaces();
        let surfaces: Vec<Surface> = world_surfaces
            .iter()
            .map(|s| match s.frame {
                SurfaceFrame::World => s.transformed(&rotation, &translation),
                SurfaceFrame::Sensor => s.clone(),
            })
            .collect();
        let mut view = SensorView {
            surfaces,
            frequency_hz,
            wavelength_m,
            specular_transmission: Vec::new(),
            sources: Vec::new(),
            clutter_sources: 0,
        };
        view.specular_transmission = (0..view.surfaces.len())
            .map(|w| {
                let s = &view.surfaces[w];
                let foot = array_centre - s.normal * s.height(&array_centre);
                let t = view.transmission(&array_centre, &foot, &[w]);
                t * t
            })
            .collect();
        let point_likes: Vec<PointLike> =
            scene.point_likes().iter().map(|p| p.transformed(&rotation, &translation)).collect();
        for p in &point_likes {
            view.add_point_like(p, &array_centre);
        }
        if scene.clutter.enabled {
            let samples = sample_clutter(&world_surfaces, scene.clutter.spacing_m, seed);
            for sample in samples {
                let position = rotation * sample.position + translation;
                if let Some(source) = view.clutter_source(position, sample, &array_centre) {
                    view.sources.push(source);
                    view.clutter_sources += 1;
                }
            }
        }
        view
    }

    /// The surface's reflection and insertion transmission for a wave travelling along `dir`.
    pub fn response(&self, surface: usize, dir: &Vector3<f64>) -> SlabResponse {
        let s = &self.surfaces[surface];
        match s.optics {
            SurfaceOptics::FixedReflection { magnitude } => {
                SlabResponse { reflection: Complex64::new(-magnitude, 0.0), transmission: Complex64::new(0.0, 0.0) }
            }
            SurfaceOptics::Slab { material, thickness_m } => {
                let k = dir.normalize();
                let cos_incidence = k.dot(&s.normal).abs();
                material.slab_mixed(thickness_m, self.frequency_hz, cos_incidence, te_power_fraction(&k, &s.normal))
            }
        }
    }

    /// Product of the insertion transmissions of every surface (but `exclude`) that the segment
    /// a -> b crosses.
    pub fn transmission(&self, a: &Vector3<f64>, b: &Vector3<f64>, exclude: &[usize]) -> Complex64 {
        let mut t = Complex64::new(1.0, 0.0);
        for (w, s) in self.surfaces.iter().enumerate() {
            if exclude.contains(&w) {
                continue;
            }
            let (ha, hb) = (s.height(a), s.height(b));
            if ha * hb >= 0.0 {
                continue;
            }
            let crossing = a + (b - a) * (ha / (ha - hb));
            if s.contains(&crossing) {
                t *= self.response(w, &(b - a)).transmission;
                if t == Complex64::new(0.0, 0.0) {
                    return t;
                }
            }
        }
        t
    }

    /// The point scatterer and its ghosts with every surface.
    fn add_point_like(&mut self, p: &PointLike, array_centre: &Vector3<f64>) {
        let centre = p.phase_centre(array_centre);
        let radar_factor =
            |sigma: f64| (sigma * self.wavelength_m.powi(2) / (4.0 * std::f64::consts::PI).powi(3)).sqrt();
        let direct = self.transmission(array_centre, &centre, &[]);
        let sigma_direct = p.rcs_m2(&(array_centre - centre), self.wavelength_m);
        if sigma_direct > 0.0 && direct != Complex64::new(0.0, 0.0) {
            self.sources.push(PointSource {
                tx_point: centre,
                rx_point: centre,
                kappa: radar_factor(sigma_direct) * direct * direct,
            });
        }
        for w in 0..self.surfaces.len() {
            let s = &self.surfaces[w];
            let (h_array, h_target) = (s.height(array_centre), s.height(&centre));
            if h_array * h_target <= 0.0 {
                continue;
            }
            let image = centre - s.normal * (2.0 * h_target);
            // The specular point of the array -> image leg.
            let specular = array_centre + (image - array_centre) * (h_array / (h_array - s.height(&image)));
            if specular.y <= 0.0 || !s.contains(&specular) {
                continue;
            }
            let reflection = self.response(w, &(specular - array_centre)).reflection;
            let sigma_via_wall = p.rcs_m2(&(specular - centre), self.wavelength_m);
            let leg_array_wall = self.transmission(array_centre, &specular, &[w]);
            let leg_wall_target = self.transmission(&specular, &centre, &[w]);
            let via_wall = reflection * leg_array_wall * leg_wall_target;
            if via_wall == Complex64::new(0.0, 0.0) || sigma_via_wall <= 0.0 {
                continue;
            }
            let single = radar_factor((sigma_via_wall * sigma_direct).sqrt()) * via_wall * direct;
            if sigma_direct > 0.0 && direct != Complex64::new(0.0, 0.0) {
                self.sources.push(PointSource { tx_point: image, rx_point: centre, kappa: single });
                self.sources.push(PointSource { tx_point: centre, rx_point: image, kappa: single });
            }
            self.sources.push(PointSource {
                tx_point: image,
                rx_point: image,
                kappa: radar_factor(sigma_via_wall) * via_wall * via_wall,
            });
        }
    }

    fn clutter_source(
        &self,
        position: Vector3<f64>,
        sample: ClutterSample,
        array_centre: &Vector3<f64>,
    ) -> Option<PointSource> {
        if position.y <= 0.0 {
            return None;
        }
        let s = &self.surfaces[sample.surface];
        let to_scatterer = position - array_centre;
        let cos_incidence = (to_scatterer.normalize().dot(&s.normal)).abs();
        let reflection = self.response(sample.surface, &to_scatterer).reflection;
        let sigma0 = 4.0 * s.roughness.powi(2) * reflection.norm_sqr() * cos_incidence * cos_incidence;
        let transmission = self.transmission(array_centre, &position, &[sample.surface]);
        if sigma0 <= 0.0 || transmission == Complex64::new(0.0, 0.0) {
            return None;
        }
        let sigma = sigma0 * sample.area_m2;
        let amplitude = (sigma * self.wavelength_m.powi(2) / (4.0 * std::f64::consts::PI).powi(3)).sqrt();
        Some(PointSource {
            tx_point: position,
            rx_point: position,
            kappa: Complex64::from_polar(amplitude, sample.phase_rad) * transmission * transmission,
        })
    }

    /// The first-order specular path of every surface for one pair.
    pub fn specular_paths(&self, p_t: &Vector3<f64>, p_r: &Vector3<f64>, rf: &RfParams, out: &mut Vec<PairPath>) {
        for (w, s) in self.surfaces.iter().enumerate() {
            let height_t = s.height(p_t);
            let height_r = s.height(p_r);
            // Both elements strictly on the same side: otherwise the plane passes through the array.
            if height_t * height_r <= 0.0 || self.specular_transmission[w] == Complex64::new(0.0, 0.0) {
                continue;
            }
            let image_r = p_r - s.normal * (2.0 * height_r);
            let to_image = image_r - p_t;
            let specular = p_t + to_image * (height_t / (height_t + height_r));
            if specular.y <= 0.0 || !s.contains(&specular) {
                continue;
            }
            let gain =
                rf.element_gain_toward((specular - p_t).into()) * rf.element_gain_toward((specular - p_r).into());
            if gain <= 0.0 {
                continue;
            }
            let d = to_image.norm();
            let reflection = self.response(w, &(specular - p_t)).reflection;
            out.push(PairPath {
                coefficient: reflection
                    * self.specular_transmission[w]
                    * (gain.sqrt() * self.wavelength_m / (4.0 * std::f64::consts::PI * d)
                        * rf.path_amplitude_factor(d)),
                delay_s: d / rascene_proto::SPEED_OF_LIGHT_M_S,
            });
        }
    }
}

/// Power fraction of a field along [`ELEMENT_POLARISATION`] that is TE for a wave along `k`
/// meeting a surface of normal `n`; 1/2 at normal incidence, where TE and TM coincide.
fn te_power_fraction(k: &Vector3<f64>, n: &Vector3<f64>) -> f64 {
    let te_axis = k.cross(n);
    let field = ELEMENT_POLARISATION - k * ELEMENT_POLARISATION.dot(k);
    if te_axis.norm() < 1e-9 || field.norm() < 1e-9 {
        return 0.5;
    }
    (field.normalize().dot(&te_axis.normalize())).powi(2)
}

/// Clutter scatterers of every finite world surface with roughness, in surface order; each
/// rectangle is tiled exactly by cells no larger than `spacing_m`.
fn sample_clutter(surfaces: &[Surface], spacing_m: f64, seed: u64) -> Vec<ClutterSample> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(CLUTTER_STREAM);
    let mut samples = Vec::new();
    for (w, s) in surfaces.iter().enumerate() {
        let (Some((nu, nv)), Some([a, b])) = (s.clutter_grid(spacing_m), s.half_extent_m) else { continue };
        let (du, dv) = (2.0 * a / nu as f64, 2.0 * b / nv as f64);
        for i in 0..nu {
            for j in 0..nv {
                let u = -a + du * (i as f64 + rng.gen::<f64>());
                let v = -b + dv * (j as f64 + rng.gen::<f64>());
                samples.push(ClutterSample {
                    position: s.origin + s.axis_u * u + s.axis_v * v,
                    surface: w,
                    area_m2: du * dv,
                    phase_rad: rng.gen_range(0.0..std::f64::consts::TAU),
                });
            }
        }
    }
    samples
}
