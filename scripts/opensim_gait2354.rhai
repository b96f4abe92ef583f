// The full marker set of OpenSim's gait2354 example (Delp et al. 1990; opensim-models
// Pipelines/Gait2354_Simbody: subject01_static.trc, subject01_walk1.trc) on the default humanoid.
//
//   primo run scripts/opensim_gait2354.rhai --recording WALK.trc --calibration STATIC.trc
//   primo calibrate --recipe scripts/opensim_gait2354.rhai --recording STATIC.trc --out subject01.ron
//
// Every marker is a position constraint on the segment that carries it, following its sensor. The
// segment of each marker and the weights are OpenSim's (subject01_simbody.osim: the body of each
// model marker; subject01_Setup_IK.xml: the IK weights, 10 on the pelvis, heels and toe tips, 1 on
// the thigh, shank, foot and sternum markers, 0.5 on the acromia, 0.1 on the top of the head).
// Markers OpenSim's IK leaves out (arms, temples) and the static-only knee and ankle markers are
// weight 1. The offsets below are initial guesses, in centimetres, in the humanoid's segment frames
// (+X right, +Y forward, +Z up at rest): the osim marker locations mapped from OpenSim's axes
// (X forward, Y up, Z right) to the humanoid's and moved from OpenSim's body origins to the
// humanoid's joints; arm and temple markers by anatomy. calibrate() refines them (and the segment
// lengths) on the static trial, so a guess within a few centimetres is enough.
//
// Priorities: ONE level, weighted least squares, as OpenSim's IK. The figure of merit is the marker
// RMS, and skin markers disagree with any rigid-segment model by about a centimetre (soft tissue
// artefact), so no marker is exactly right: a strict priority for the pelvis or the feet would meet
// those markers exactly and push their share of the disagreement onto every other marker, raising
// the RMS. The weights express the same preference softly. The level's tolerance (2 mm, about the
// markers' noise) only lets a frame stop early when every marker is met.
// Below every marker: a weak attraction to the neutral (standing) posture, for what no marker sees (toe hinges,
// wrist deviation, axial twists of segments whose markers are nearly collinear with their axis).

// Calibration: from the static trial given with `primo run --calibration FILE` (every frame of it,
// ten of them used), else from the first second of the trial itself; marker offsets and segment
// scales. No file is named here: a recipe shared with others cannot know where their data lives.
calibrate(#{ scale: true });

// One sensor-bound marker: sensor s on joint j at (x, y, z) metres in j's frame, weight w.
fn marker(j, s, x, y, z, w) {
    position(j, #{ name: s, offset: vec3(x, y, z), goal: sensor(s), weight: w, tolerance: 0.002, ramp: 0.05 });
}

// Pelvis (humanoid_root, at the midpoint of the hip joint centres). Weight 10 as in OpenSim: three
// markers on one rigid bone place the root, which carries everything.
marker("humanoid_root", "R.ASIS", 0.13, 0.10, 0.10, 10.0);
marker("humanoid_root", "L.ASIS", -0.13, 0.10, 0.10, 10.0);
marker("humanoid_root", "V.Sacral", 0.01, -0.10, 0.11, 10.0);

// Thighs (X_hip: the thigh segment, origin at the hip joint centre). The knee epicondyle markers are
// in the static trial only: they fix the knee's axis and the thigh length during calibration and are
// inactive (no sample) in the walking trial.
marker("r_hip", "R.Thigh.Upper", 0.09, 0.05, -0.22, 1.0);
marker("r_hip", "R.Thigh.Front", -0.01, 0.11, -0.28, 1.0);
marker("r_hip", "R.Thigh.Rear", 0.08, 0.04, -0.34, 1.0);
marker("r_hip", "R.Knee.Lat", 0.06, 0.00, -0.43, 1.0);
marker("r_hip", "R.Knee.Med", -0.06, 0.00, -0.44, 1.0);
marker("l_hip", "L.Thigh.Upper", -0.09, 0.04, -0.21, 1.0);
marker("l_hip", "L.Thigh.Front", -0.02, 0.11, -0.25, 1.0);
marker("l_hip", "L.Thigh.Rear", -0.08, 0.03, -0.32, 1.0);
marker("l_hip", "L.Knee.Lat", -0.06, 0.00, -0.45, 1.0);
marker("l_hip", "L.Knee.Med", 0.05, 0.00, -0.45, 1.0);

// Shanks (X_knee: origin at the knee joint centre). Malleolus markers: static trial only, as above.
marker("r_knee", "R.Shank.Upper", 0.07, -0.02, -0.06, 1.0);
marker("r_knee", "R.Shank.Front", 0.02, 0.05, -0.10, 1.0);
marker("r_knee", "R.Shank.Rear", 0.08, -0.01, -0.15, 1.0);
marker("r_knee", "R.Ankle.Lat", 0.05, 0.00, -0.43, 1.0);
marker("r_knee", "R.Ankle.Med", -0.03, 0.00, -0.42, 1.0);
marker("l_knee", "L.Shank.Upper", -0.08, 0.00, -0.07, 1.0);
marker("l_knee", "L.Shank.Front", -0.02, 0.05, -0.12, 1.0);
marker("l_knee", "L.Shank.Rear", -0.09, -0.01, -0.11, 1.0);
marker("l_knee", "L.Ankle.Lat", -0.05, 0.00, -0.43, 1.0);
marker("l_knee", "L.Ankle.Med", 0.04, 0.01, -0.41, 1.0);

// Feet (X_ankle: origin at the ankle joint centre). gait2354 puts every foot marker, the toe markers
// included, on the calcaneus; so does this recipe (on X_ankle, not on the toe hinge, which then
// follows the rest attraction as gait2354's locked mtp joint stays put). Heel and toe tip weight 10.
marker("r_ankle", "R.Heel", 0.00, -0.07, -0.03, 10.0);
marker("r_ankle", "R.Midfoot.Sup", -0.03, 0.07, -0.02, 1.0);
marker("r_ankle", "R.Midfoot.Lat", 0.08, 0.06, -0.04, 1.0);
marker("r_ankle", "R.Toe.Lat", 0.08, 0.15, -0.06, 1.0);
marker("r_ankle", "R.Toe.Med", -0.02, 0.16, -0.04, 1.0);
marker("r_ankle", "R.Toe.Tip", 0.01, 0.22, -0.04, 10.0);
marker("l_ankle", "L.Heel", 0.00, -0.08, -0.02, 10.0);
marker("l_ankle", "L.Midfoot.Sup", 0.03, 0.10, -0.02, 1.0);
marker("l_ankle", "L.Midfoot.Lat", -0.07, 0.08, -0.02, 1.0);
marker("l_ankle", "L.Toe.Lat", -0.08, 0.14, -0.04, 1.0);
marker("l_ankle", "L.Toe.Med", 0.02, 0.16, -0.04, 1.0);
marker("l_ankle", "L.Toe.Tip", -0.01, 0.21, -0.04, 10.0);

// Trunk. Sternum on vt10 (the upper trunk); each acromion on its sternoclavicular joint (the
// acromion is on the scapula, which the clavicle carries); weights 1 and 0.5 as in OpenSim.
marker("vt10", "Sternum", 0.00, 0.07, 0.10, 1.0);
marker("r_sternoclavicular", "R.Acromium", 0.15, -0.06, 0.04, 0.5);
marker("l_sternoclavicular", "L.Acromium", -0.15, -0.05, 0.06, 0.5);

// Head (skullbase). gait2354's head is welded to its torso, hence OpenSim's 0.1 on Top.Head; the
// humanoid has a neck, so the head markers place the head without pulling the trunk: weight 1.
marker("skullbase", "Top.Head", 0.01, 0.03, 0.20, 1.0);
marker("skullbase", "R.Temple", 0.07, 0.08, 0.08, 1.0);
marker("skullbase", "L.Temple", -0.07, 0.08, 0.08, 1.0);

// Arms (gait2354 has none; by anatomy, the forearm in the neutral position of the rest pose, thumb
// forward): biceps belly and lateral epicondyle on the upper arm (X_shoulder), the radial (Lat) and
// ulnar (Med) styloids on the forearm (X_elbow).
marker("r_shoulder", "R.Bicep", 0.03, 0.03, -0.15, 1.0);
marker("r_shoulder", "R.Elbow", 0.04, 0.00, -0.28, 1.0);
marker("r_elbow", "R.Wrist.Lat", 0.00, 0.03, -0.26, 1.0);
marker("r_elbow", "R.Wrist.Med", 0.00, -0.03, -0.26, 1.0);
marker("l_shoulder", "L.Bicep", -0.03, 0.03, -0.15, 1.0);
marker("l_shoulder", "L.Elbow", -0.04, 0.00, -0.28, 1.0);
marker("l_elbow", "L.Wrist.Lat", 0.00, 0.03, -0.26, 1.0);
marker("l_elbow", "L.Wrist.Med", 0.00, -0.03, -0.26, 1.0);

// Below every level: the neutral (standing) posture, weakly.
posture("neutral", 0.05);
