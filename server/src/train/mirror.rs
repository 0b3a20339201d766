//! The robot's left-right mirror (the sagittal plane y = 0), for symmetry augmentation: joint
//! vectors swap left and right with the signs of roll and yaw joints flipped; vectors flip y;
//! angular velocities flip x and z.

/// Motor-order permutation and signs: `mirrored[i] = sign[i] * v[source[i]]`.
#[derive(Clone, Debug, PartialEq)]
pub struct JointMirror {
    /// Per output index, the index it is taken from.
    pub source: Vec<usize>,
    /// Per output index, the sign applied (±1).
    pub sign: Vec<f64>,
}

impl JointMirror {
    /// The H12 in motor order: legs 0-5 <-> 6-11, torso 12, arms 13-19 <-> 20-26.
    pub fn h12() -> JointMirror {
        // Per joint within a leg: yaw, pitch, roll, knee, ankle pitch, ankle roll.
        let leg = [-1.0, 1.0, -1.0, 1.0, 1.0, -1.0];
        // Per joint within an arm: shoulder pitch, roll, yaw, elbow, wrist roll, pitch, yaw.
        let arm = [1.0, -1.0, -1.0, 1.0, -1.0, 1.0, -1.0];
        let mut source = vec![0; 27];
        let mut sign = vec![1.0; 27];
        for k in 0..6 {
            source[k] = 6 + k;
            source[6 + k] = k;
            sign[k] = leg[k];
            sign[6 + k] = leg[k];
        }
        source[12] = 12;
        sign[12] = -1.0;
        for k in 0..7 {
            source[13 + k] = 20 + k;
            source[20 + k] = 13 + k;
            sign[13 + k] = arm[k];
            sign[20 + k] = arm[k];
        }
        JointMirror { source, sign }
    }

    /// The mirror restricted to a subset of joints (e.g. the 12 action joints), in that order.
    pub fn restricted(&self, joints: &[usize]) -> JointMirror {
        let position = |m: usize| joints.iter().position(|&j| j == m).expect("the subset is closed under mirroring");
        JointMirror {
            source: joints.iter().map(|&j| position(self.source[j])).collect(),
            sign: joints.iter().map(|&j| self.sign[j]).collect(),
        }
    }

    /// Writes the mirror of `v` into `out` (both of the mirror's length).
    pub fn apply(&self, v: &[f32], out: &mut [f32]) {
        for (i, o) in out.iter_mut().enumerate() {
            *o = self.sign[i] as f32 * v[self.source[i]];
        }
    }
}

/// How to mirror each block of a flat vector.
#[derive(Clone, Debug, PartialEq)]
pub enum Block {
    /// Unchanged (heights, scalars).
    Same(usize),
    /// A polar vector (x, y, z) -> (x, -y, z): gravity, linear velocity, forces.
    Polar,
    /// An axial vector (x, y, z) -> (-x, y, -z): angular velocity.
    Axial,
    /// A velocity command (vx, vy, yaw rate) -> (vx, -vy, -yaw rate).
    Command,
    /// Joints in a given mirror.
    Joints(JointMirror),
    /// Two polar vectors for the left and right hand, swapped.
    HandPair,
}

impl Block {
    /// Length of the block in the flat vector.
    pub fn size(&self) -> usize {
        match self {
            Block::Same(n) => *n,
            Block::Polar | Block::Axial | Block::Command => 3,
            Block::Joints(m) => m.source.len(),
            Block::HandPair => 6,
        }
    }

    fn apply(&self, v: &[f32], out: &mut [f32]) {
        match self {
            Block::Same(_) => out.copy_from_slice(v),
            Block::Polar => out.copy_from_slice(&[v[0], -v[1], v[2]]),
            Block::Axial => out.copy_from_slice(&[-v[0], v[1], -v[2]]),
            Block::Command => out.copy_from_slice(&[v[0], -v[1], -v[2]]),
            Block::Joints(m) => m.apply(v, out),
            Block::HandPair => out.copy_from_slice(&[v[3], -v[4], v[5], v[0], -v[1], v[2]]),
        }
    }
}

/// A flat vector's layout as blocks, mirrored block by block.
#[derive(Clone, Debug, PartialEq)]
pub struct VectorMirror {
    /// The blocks in order, back to back.
    pub blocks: Vec<Block>,
}

impl VectorMirror {
    /// Length of the flat vector: the blocks' sizes summed.
    pub fn size(&self) -> usize {
        self.blocks.iter().map(Block::size).sum()
    }

    /// `repeat` copies of the layout back to back (a history).
    pub fn repeated(&self, repeat: usize) -> VectorMirror {
        VectorMirror { blocks: (0..repeat).flat_map(|_| self.blocks.clone()).collect() }
    }

    /// This layout followed by `other`'s.
    pub fn then(mut self, other: &VectorMirror) -> VectorMirror {
        self.blocks.extend(other.blocks.iter().cloned());
        self
    }

    /// The mirror of `v` (whose length must be [`VectorMirror::size`]).
    pub fn apply(&self, v: &[f32]) -> Vec<f32> {
        assert_eq!(v.len(), self.size(), "mirror: the vector does not have the layout's size");
        let mut out = vec![0.0; v.len()];
        let mut at = 0;
        for b in &self.blocks {
            let n = b.size();
            b.apply(&v[at..at + n], &mut out[at..at + n]);
            at += n;
        }
        out
    }

    /// o_t of the paper (SPEC 3): command, h_cmd, angular velocity, gravity, q - q0, dq, last action.
    pub fn paper_step() -> VectorMirror {
        let joints = JointMirror::h12();
        let actions = joints.restricted(&(0..12).collect::<Vec<_>>());
        VectorMirror {
            blocks: vec![
                Block::Command,
                Block::Same(1),
                Block::Axial,
                Block::Polar,
                Block::Joints(joints.clone()),
                Block::Joints(joints),
                Block::Joints(actions),
            ],
        }
    }

    /// The context encoder's input (SPEC 4): the 15 upper-body joint positions (raw, not
    /// relative to q0: the mirror of a configuration is a configuration) and the two hand forces,
    /// which swap hands and flip y.
    pub fn encoder_input() -> VectorMirror {
        let upper_body = &crate::model::JointTables::h12().groups.upper_body;
        VectorMirror { blocks: vec![Block::Joints(JointMirror::h12().restricted(upper_body)), Block::HandPair] }
    }

    /// The 12 leg actions (motor order), mirrored as joints.
    pub fn actions() -> VectorMirror {
        VectorMirror { blocks: vec![Block::Joints(JointMirror::h12().restricted(&(0..12).collect::<Vec<_>>()))] }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn mirroring_twice_is_the_identity_and_swaps_sides() {
        let m = VectorMirror::paper_step();
        assert_eq!(m.size(), 76);
        let v: Vec<f32> = (0..76).map(|i| i as f32 * 0.1 - 3.0).collect();
        assert_eq!(m.apply(&m.apply(&v)), v);
        let mirrored = m.apply(&v);
        // q - q0 block starts at 10: left hip pitch (motor 1) takes the right's (motor 7), same sign;
        // left hip roll (2) takes minus the right's (8).
        assert_eq!(mirrored[10 + 1], v[10 + 7]);
        assert_eq!(mirrored[10 + 2], -v[10 + 8]);
        assert_eq!(mirrored[10 + 12], -v[10 + 12]);
        assert_eq!(mirrored[10 + 16], v[10 + 23]);
        // Gravity (7..10) flips y; angular velocity (4..7) flips x and z.
        assert_eq!(&mirrored[4..10], &[-v[4], v[5], -v[6], v[7], -v[8], v[9]]);
    }

    #[test]
    fn the_encoder_input_mirror_swaps_arms_and_hands() {
        let m = VectorMirror::encoder_input();
        assert_eq!(m.size(), 21);
        let v: Vec<f32> = (0..21).map(|i| i as f32 * 0.3 - 2.0).collect();
        assert_eq!(m.apply(&m.apply(&v)), v);
        let mirrored = m.apply(&v);
        // Torso yaw flips; left shoulder pitch (1) takes the right's (8); left shoulder roll (2)
        // takes minus the right's (9); the left force takes the right's with y flipped.
        assert_eq!(mirrored[0], -v[0]);
        assert_eq!(mirrored[1], v[8]);
        assert_eq!(mirrored[2], -v[9]);
        assert_eq!(&mirrored[15..21], &[v[18], -v[19], v[20], v[15], -v[16], v[17]]);
    }

    #[test]
    fn the_default_pose_is_its_own_mirror() {
        let q0 = crate::model::JointTables::h12().default_pose();
        let m = JointMirror::h12();
        let q: Vec<f32> = q0.iter().map(|v| *v as f32).collect();
        let mut out = vec![0.0; 27];
        m.apply(&q, &mut out);
        assert_eq!(out, q);
        // Joint limits mirror onto each other exactly.
        let model = crate::model::urdf::h12();
        for (i, j) in model.joints.iter().enumerate() {
            let other = &model.joints[m.source[i]].limits;
            let (lo, hi) =
                if m.sign[i] > 0.0 { (other.lower_rad, other.upper_rad) } else { (-other.upper_rad, -other.lower_rad) };
            assert!((lo - j.limits.lower_rad).abs() < 1e-9 && (hi - j.limits.upper_rad).abs() < 1e-9, "{}", j.name);
        }
    }
}
