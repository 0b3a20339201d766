//! URDF → [`RobotModel`], through urdf-rs.
//!
//! The project's own H12 model (`assets/h12.urdf`) is built in. Other URDFs of the robot load too —
//! Unitree's official `h1_2_handless.urdf` unchanged, or the FAME authors' variant with the paper's
//! joint names — and are completed from the project's model: mesh collision shapes are replaced
//! by the project's primitives for the same link (meshes are poor contact geometry; links with
//! no collision shape get the project's too), and frames
//! the project defines (the hand points) are added where missing.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use nalgebra::{Isometry3, Matrix3, Translation3, Unit, UnitQuaternion, Vector3};

use super::{Body, Frame, Geometry, Inertia, Joint, JointLimits, ModelError, RobotModel, Shape};

/// The project's H12 description, embedded so the binary works from anywhere.
pub const H12_URDF: &str = include_str!("../../../assets/h12.urdf");

/// How to complete or dress a loaded model.
#[derive(Clone, Debug, Default)]
pub struct LoadOptions {
    /// Folder that relative mesh file names are resolved against (the URDF's folder).
    pub base_dir: Option<PathBuf>,
    /// A folder of Unitree's STL meshes (`pelvis.STL`, `left_knee_link.STL`, ...): where given, each
    /// link whose mesh is found there is drawn with it instead of the primitives.
    pub mesh_dir: Option<PathBuf>,
}

/// The paper and the FAME authors' URDF name joints 16/17 (and 23/24) `elbow_pitch` and
/// `elbow_roll`; Unitree's current URDF calls them `elbow` and `wrist_roll`. Same axes, same
/// offsets: map the paper's names onto Unitree's.
pub fn canonical_name(name: &str) -> String {
    name.replace("elbow_pitch", "elbow").replace("elbow_roll", "wrist_roll")
}

/// The project's H12 model (primitive geometry), built once per process.
pub fn h12() -> &'static RobotModel {
    static MODEL: OnceLock<RobotModel> = OnceLock::new();
    MODEL.get_or_init(|| build(H12_URDF, &LoadOptions::default()).expect("the embedded assets/h12.urdf is valid"))
}

/// The project's H12 model with options (for instance official meshes as visuals).
pub fn h12_with(options: &LoadOptions) -> Result<RobotModel, ModelError> {
    let mut model = h12().clone();
    if let Some(dir) = &options.mesh_dir {
        use_meshes_from(&mut model, dir);
    }
    Ok(model)
}

/// Loads any URDF of the robot and completes it from the project's model (see the module docs).
pub fn from_urdf_str(xml: &str, options: &LoadOptions) -> Result<RobotModel, ModelError> {
    let mut model = build(xml, options)?;
    complete_from(&mut model, h12());
    if let Some(dir) = &options.mesh_dir {
        use_meshes_from(&mut model, dir);
    }
    Ok(model)
}

/// Reads a URDF file and loads it as [`from_urdf_str`] does; relative mesh names resolve against
/// the file's folder unless `options.base_dir` says otherwise.
pub fn from_urdf_file(path: &Path, options: &LoadOptions) -> Result<RobotModel, ModelError> {
    let xml =
        std::fs::read_to_string(path).map_err(|source| ModelError::Io { path: path.display().to_string(), source })?;
    let mut options = options.clone();
    if options.base_dir.is_none() {
        options.base_dir = path.parent().map(Path::to_path_buf);
    }
    from_urdf_str(&xml, &options)
}

fn isometry(pose: &urdf_rs::Pose) -> Isometry3<f64> {
    let [x, y, z] = pose.xyz.0;
    let [roll, pitch, yaw] = pose.rpy.0;
    // URDF's rpy is the fixed-axis X-Y-Z rotation Rz(yaw) Ry(pitch) Rx(roll): nalgebra's order.
    Isometry3::from_parts(Translation3::new(x, y, z), UnitQuaternion::from_euler_angles(roll, pitch, yaw))
}

fn inertia_of(link: &urdf_rs::Link) -> Inertia {
    let inertial = &link.inertial;
    let i = &inertial.inertia;
    let in_inertial_axes = Matrix3::new(i.ixx, i.ixy, i.ixz, i.ixy, i.iyy, i.iyz, i.ixz, i.iyz, i.izz);
    let frame = isometry(&inertial.origin);
    let r = frame.rotation.to_rotation_matrix();
    Inertia {
        mass_kg: inertial.mass.value,
        com_m: frame.translation.vector,
        rotational_kgm2: r * in_inertial_axes * r.transpose(),
    }
}

fn resolve_mesh(filename: &str, base_dir: Option<&Path>) -> String {
    let stripped = filename.strip_prefix("file://").unwrap_or(filename);
    match base_dir {
        Some(dir) if !stripped.starts_with("package://") && Path::new(stripped).is_relative() => {
            dir.join(stripped).display().to_string()
        }
        _ => stripped.to_string(),
    }
}

fn geometry_of(g: &urdf_rs::Geometry, base_dir: Option<&Path>) -> Geometry {
    match g {
        urdf_rs::Geometry::Box { size } => Geometry::Box { size_m: Vector3::from(size.0) },
        urdf_rs::Geometry::Cylinder { radius, length } => Geometry::Cylinder { radius_m: *radius, length_m: *length },
        urdf_rs::Geometry::Capsule { radius, length } => Geometry::Capsule { radius_m: *radius, length_m: *length },
        urdf_rs::Geometry::Sphere { radius } => Geometry::Sphere { radius_m: *radius },
        urdf_rs::Geometry::Mesh { filename, scale } => Geometry::Mesh {
            path: resolve_mesh(filename, base_dir),
            scale: scale.map(|s| Vector3::from(s.0)).unwrap_or_else(|| Vector3::repeat(1.0)),
        },
    }
}

/// urdf-rs requires a `name` on every `<material>`; Unitree's URDF leaves it out (urdfdom-based
/// parsers complain too). An empty name means "no named material", which is what the file means.
fn name_unnamed_materials(xml: &str) -> String {
    xml.replace("<material>", "<material name=\"\">")
}

/// Parses and builds the tree, without completing it from the project's model.
fn build(xml: &str, options: &LoadOptions) -> Result<RobotModel, ModelError> {
    let robot =
        urdf_rs::read_from_string(&name_unnamed_materials(xml)).map_err(|e| ModelError::Parse(e.to_string()))?;
    let base_dir = options.base_dir.as_deref();

    let links: Vec<(String, &urdf_rs::Link)> = robot.links.iter().map(|l| (canonical_name(&l.name), l)).collect();
    let link_index = |name: &str| links.iter().position(|(n, _)| n == name);
    let joints: Vec<ParsedJoint> = robot
        .joints
        .iter()
        .map(|j| {
            let parent = link_index(&canonical_name(&j.parent.link));
            let child = link_index(&canonical_name(&j.child.link));
            match (parent, child) {
                (Some(p), Some(c)) => Ok((canonical_name(&j.name), p, c, j)),
                _ => Err(ModelError::DanglingJoint(j.name.clone())),
            }
        })
        .collect::<Result<_, _>>()?;

    let roots: Vec<usize> = (0..links.len()).filter(|&l| !joints.iter().any(|j| j.2 == l)).collect();
    let root = match roots.as_slice() {
        [] => return Err(ModelError::NoRoot),
        [r] => *r,
        _ => {
            return Err(ModelError::SeveralRoots(roots.iter().map(|&r| links[r].0.clone()).collect()));
        }
    };

    let mut builder = Builder {
        links: &links,
        joints: &joints,
        base_dir,
        model: RobotModel {
            name: robot.name.clone(),
            bodies: vec![Body {
                name: links[root].0.clone(),
                parent: None,
                placement_in_parent: Isometry3::identity(),
                inertia: Inertia::zero(),
                visuals: Vec::new(),
                collisions: Vec::new(),
            }],
            joints: Vec::new(),
            frames: Vec::new(),
            children: vec![Vec::new()],
        },
    };
    builder.visit(root, 0, Isometry3::identity())?;
    Ok(builder.model)
}

type ParsedJoint<'a> = (String, usize, usize, &'a urdf_rs::Joint);

struct Builder<'a> {
    links: &'a [(String, &'a urdf_rs::Link)],
    joints: &'a [ParsedJoint<'a>],
    base_dir: Option<&'a Path>,
    model: RobotModel,
}

impl Builder<'_> {
    /// Adds `link` to `body` (whose frame sees the link frame at `in_body`), then its subtree:
    /// depth-first, children in document order, as Pinocchio's parser walks a URDF. So joint
    /// order is reproducible and, for Unitree's files, equals the motor order; and bodies are
    /// stored parents first with joint `i` moving body `i + 1`.
    fn visit(&mut self, link: usize, body: usize, in_body: Isometry3<f64>) -> Result<(), ModelError> {
        let (name, urdf_link) = &self.links[link];
        let b = &mut self.model.bodies[body];
        b.inertia = b.inertia.lumped_with(&inertia_of(urdf_link), &in_body);
        for v in &urdf_link.visual {
            b.visuals.push(Shape {
                origin: in_body * isometry(&v.origin),
                geometry: geometry_of(&v.geometry, self.base_dir),
                rgba: v.material.as_ref().and_then(|m| m.color.as_ref()).map(|c| c.rgba.0),
            });
        }
        for c in &urdf_link.collision {
            b.collisions.push(Shape {
                origin: in_body * isometry(&c.origin),
                geometry: geometry_of(&c.geometry, self.base_dir),
                rgba: None,
            });
        }
        self.model.frames.push(Frame { name: name.clone(), body, placement: in_body });

        for (joint_name, _, child, joint) in self.joints.iter().filter(|j| j.1 == link) {
            let origin = in_body * isometry(&joint.origin);
            match joint.joint_type {
                urdf_rs::JointType::Fixed => self.visit(*child, body, origin)?,
                urdf_rs::JointType::Revolute | urdf_rs::JointType::Continuous => {
                    let continuous = joint.joint_type == urdf_rs::JointType::Continuous;
                    let limit = &joint.limit;
                    let new_body = self.model.bodies.len();
                    self.model.bodies.push(Body {
                        name: self.links[*child].0.clone(),
                        parent: Some(body),
                        placement_in_parent: origin,
                        inertia: Inertia::zero(),
                        visuals: Vec::new(),
                        collisions: Vec::new(),
                    });
                    self.model.children.push(Vec::new());
                    self.model.children[body].push(new_body);
                    self.model.joints.push(Joint {
                        name: joint_name.clone(),
                        axis: Unit::new_normalize(Vector3::from(joint.axis.xyz.0)),
                        limits: JointLimits {
                            lower_rad: if continuous { f64::NEG_INFINITY } else { limit.lower },
                            upper_rad: if continuous { f64::INFINITY } else { limit.upper },
                            effort_nm: limit.effort,
                            velocity_radps: limit.velocity,
                        },
                    });
                    self.visit(*child, new_body, Isometry3::identity())?;
                }
                ref other => {
                    return Err(ModelError::UnsupportedJoint {
                        joint: joint.name.clone(),
                        kind: format!("{other:?}").to_lowercase(),
                    });
                }
            }
        }
        Ok(())
    }
}

/// Completes a model loaded from someone else's URDF with the project's parts: primitive
/// collision shapes where the file has meshes, and the project's frames (hand points) where the
/// file lacks them. Both attach to bodies of the same name, whose frames coincide.
fn complete_from(model: &mut RobotModel, reference: &RobotModel) {
    for body in &mut model.bodies {
        // A file's own primitives are kept; meshes, or no shapes at all (Unitree's file has
        // none on some links, the hands among them), get the project's, so contact behaves the
        // same whichever description of the robot is loaded.
        let has_mesh = body.collisions.iter().any(|c| matches!(c.geometry, Geometry::Mesh { .. }));
        if has_mesh || body.collisions.is_empty() {
            body.collisions = match reference.bodies.iter().find(|b| b.name == body.name) {
                Some(project_body) => project_body.collisions.clone(),
                None => body.collisions.drain(..).filter(|c| !matches!(c.geometry, Geometry::Mesh { .. })).collect(),
            };
        }
    }
    for frame in &reference.frames {
        if model.frame_index(&frame.name).is_some() {
            continue;
        }
        let body_name = &reference.bodies[frame.body].name;
        if let Some(body) = model.body_index(body_name) {
            model.frames.push(Frame { name: frame.name.clone(), body, placement: frame.placement });
        }
    }
}

/// Where `dir` holds an STL for a link (by its name, or without its `left_`/`right_` prefix as
/// Unitree names the shared wrist mesh), draws that body with the meshes instead of primitives.
pub fn use_meshes_from(model: &mut RobotModel, dir: &Path) {
    let find = |link: &str| {
        let bare = link.strip_prefix("left_").or_else(|| link.strip_prefix("right_")).unwrap_or(link);
        [link, bare]
            .iter()
            .flat_map(|n| [format!("{n}.STL"), format!("{n}.stl")])
            .map(|file| dir.join(file))
            .find(|p| p.is_file())
    };
    for (index, body) in model.bodies.iter_mut().enumerate() {
        let color = body.visuals.first().and_then(|v| v.rgba);
        let meshes: Vec<Shape> = model
            .frames
            .iter()
            .filter(|f| f.body == index)
            .filter_map(|f| {
                find(&f.name).map(|path| Shape {
                    origin: f.placement,
                    geometry: Geometry::Mesh { path: path.display().to_string(), scale: Vector3::repeat(1.0) },
                    rgba: color,
                })
            })
            .collect();
        if !meshes.is_empty() {
            body.visuals = meshes;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_joint_names_map_to_unitree_names() {
        assert_eq!(canonical_name("left_elbow_pitch_joint"), "left_elbow_joint");
        assert_eq!(canonical_name("right_elbow_roll_joint"), "right_wrist_roll_joint");
        assert_eq!(canonical_name("left_elbow_roll_link"), "left_wrist_roll_link");
        assert_eq!(canonical_name("torso_joint"), "torso_joint");
    }

    #[test]
    fn project_model_has_the_h12_tree() {
        let m = h12();
        assert_eq!(m.nq(), 27);
        assert_eq!(m.bodies[0].name, "pelvis");
        assert_eq!(m.joints[0].name, "left_hip_yaw_joint");
        assert_eq!(m.joints[12].name, "torso_joint");
        assert_eq!(m.joints[26].name, "right_wrist_yaw_joint");
        // Handless H1_2: the URDF's masses add up to about 66 kg (SPEC 1).
        assert!((m.total_mass_kg() - 66.0).abs() < 1.5, "{}", m.total_mass_kg());
        for f in ["imu_link", "left_hand_point", "right_hand_point", "logo_link"] {
            assert!(m.frame_index(f).is_some(), "{f}");
        }
    }

    #[test]
    fn bad_urdf_gives_an_error() {
        assert!(matches!(from_urdf_str("<robot", &LoadOptions::default()), Err(ModelError::Parse(_))));
        let two_roots = r#"<robot name="r"><link name="a"/><link name="b"/></robot>"#;
        assert!(matches!(from_urdf_str(two_roots, &LoadOptions::default()), Err(ModelError::SeveralRoots(_))));
        let prismatic = r#"<robot name="r"><link name="a"/><link name="b"/>
            <joint name="j" type="prismatic"><parent link="a"/><child link="b"/>
            <limit lower="0" upper="1" effort="1" velocity="1"/></joint></robot>"#;
        assert!(matches!(from_urdf_str(prismatic, &LoadOptions::default()), Err(ModelError::UnsupportedJoint { .. })));
    }
}
