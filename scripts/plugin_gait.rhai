// The Vicon Plug-in Gait full-body marker set (Vicon, "Plug-in Gait Reference Guide"; the model of
// Davis et al. 1991 and Kadaba et al. 1990 for the lower body) on the default humanoid.
//
//   primo run scripts/plugin_gait.rhai --recording MOTION.c3d --calibration STATIC.c3d
//   primo calibrate --recipe scripts/plugin_gait.rhai --recording STATIC.c3d --out subject.ron
//
// 35 skin markers, each a position constraint on the segment that carries it (Plug-in Gait's own
// segment for each marker), following its sensor:
//   head LFHD RFHD LBHD RBHD; thorax C7 T10 CLAV STRN RBAK; shoulders LSHO RSHO (acromio-
//   clavicular joints); arms LELB RELB (lateral epicondyles), LWRA LWRB RWRA RWRB (wrist bar, thumb
//   and little-finger sides), LFIN RFIN (second metacarpal head); pelvis LASI RASI LPSI RPSI; legs
//   LTHI RTHI (thigh wands), LKNE RKNE (lateral epicondyles), LTIB RTIB (shank wands), LANK RANK
//   (lateral malleoli), LHEE RHEE (calcaneus), LTOE RTOE (second metatarsal head).
// A marker missing in a frame (the motion trial has no LFHD, and about 10 % of its samples are
// gaps) switches its constraint off for that frame, with a 50 ms ramp.
//
// Offsets are initial guesses in the humanoid's segment frames (+X right, +Y forward, +Z up at
// rest; metres), from the marker placement of the reference guide and the humanoid's proportions;
// calibrate() refines them (and the segment lengths) on the static trial.
//
// Priorities: ONE level, weighted least squares, for the reasons given in opensim_gait2354.rhai:
// the result is judged by the marker RMS, and a strict level for the pelvis or the feet would meet
// those skin markers exactly at the expense of all the others. Weights follow OpenSim's gait
// example: 10 on the pelvis (four markers on one rigid bone place the root) and on the heels and
// toes (they carry the foot's orientation and the ground contact), 1 elsewhere. The thigh and shank
// wands are on sticks that wobble, but Plug-in Gait needs them for the segments' axial rotation, so
// they keep weight 1. Below every marker: a weak attraction to the neutral (standing) posture.

// Calibration: from the static trial given with `primo run --calibration FILE`, else from the
// first second of the trial itself; marker offsets and segment scales.
calibrate(#{ scale: true });

fn marker(j, s, x, y, z, w) {
    position(j, #{ name: s, offset: vec3(x, y, z), goal: sensor(s), weight: w, tolerance: 0.002, ramp: 0.05 });
}

// Pelvis (humanoid_root, at the midpoint of the hip joint centres).
marker("humanoid_root", "RASI", 0.12, 0.09, 0.10, 10.0);
marker("humanoid_root", "LASI", -0.12, 0.09, 0.10, 10.0);
marker("humanoid_root", "RPSI", 0.05, -0.10, 0.12, 10.0);
marker("humanoid_root", "LPSI", -0.05, -0.10, 0.12, 10.0);

// Thighs (X_hip): wand on the lower lateral third, lateral femoral epicondyle.
marker("r_hip", "RTHI", 0.09, 0.00, -0.28, 1.0);
marker("r_hip", "RKNE", 0.05, 0.00, -0.42, 1.0);
marker("l_hip", "LTHI", -0.09, 0.00, -0.28, 1.0);
marker("l_hip", "LKNE", -0.05, 0.00, -0.42, 1.0);

// Shanks (X_knee): wand on the lower lateral third, lateral malleolus.
marker("r_knee", "RTIB", 0.08, 0.00, -0.28, 1.0);
marker("r_knee", "RANK", 0.04, -0.01, -0.44, 1.0);
marker("l_knee", "LTIB", -0.08, 0.00, -0.28, 1.0);
marker("l_knee", "LANK", -0.04, -0.01, -0.44, 1.0);

// Feet (X_ankle; the toe marker is on the forefoot, behind the toe hinge, so it stays on the foot).
marker("r_ankle", "RHEE", 0.00, -0.08, -0.03, 10.0);
marker("r_ankle", "RTOE", 0.00, 0.13, -0.02, 10.0);
marker("l_ankle", "LHEE", 0.00, -0.08, -0.03, 10.0);
marker("l_ankle", "LTOE", 0.00, 0.13, -0.02, 10.0);

// Thorax (vt10, origin at the xiphion level): C7 and T10 spinous processes, jugular notch, xiphoid
// process, and RBAK (on the right scapula, Plug-in Gait's asymmetry marker, a thorax marker there).
marker("vt10", "C7", 0.00, -0.08, 0.20, 1.0);
marker("vt10", "T10", 0.00, -0.10, 0.00, 1.0);
marker("vt10", "CLAV", 0.00, 0.06, 0.17, 1.0);
marker("vt10", "STRN", 0.00, 0.09, 0.02, 1.0);
marker("vt10", "RBAK", 0.08, -0.10, 0.10, 1.0);

// Shoulders: the acromio-clavicular joint moves with the clavicle (X_sternoclavicular).
marker("r_sternoclavicular", "RSHO", 0.17, 0.00, 0.02, 1.0);
marker("l_sternoclavicular", "LSHO", -0.17, 0.00, 0.02, 1.0);

// Head (skullbase): front markers at the temples, back markers level with them.
marker("skullbase", "RFHD", 0.05, 0.09, 0.10, 1.0);
marker("skullbase", "LFHD", -0.05, 0.09, 0.10, 1.0);
marker("skullbase", "RBHD", 0.05, -0.08, 0.09, 1.0);
marker("skullbase", "LBHD", -0.05, -0.08, 0.09, 1.0);

// Arms. Lateral epicondyle on the upper arm (X_shoulder); wrist bar on the forearm (X_elbow): in the
// rest pose the forearm is neutral, so the thumb side (WRA) is forward and the little-finger side
// (WRB) behind; the finger marker on the back of the hand (X_wrist), which faces outwards at rest.
marker("r_shoulder", "RELB", 0.04, -0.01, -0.28, 1.0);
marker("r_elbow", "RWRA", 0.00, 0.035, -0.265, 1.0);
marker("r_elbow", "RWRB", 0.00, -0.035, -0.265, 1.0);
marker("r_wrist", "RFIN", 0.02, 0.02, -0.08, 1.0);
marker("l_shoulder", "LELB", -0.04, -0.01, -0.28, 1.0);
marker("l_elbow", "LWRA", 0.00, 0.035, -0.265, 1.0);
marker("l_elbow", "LWRB", 0.00, -0.035, -0.265, 1.0);
marker("l_wrist", "LFIN", -0.02, 0.02, -0.08, 1.0);

// Below every level: the neutral (standing) posture, weakly.
posture("neutral", 0.05);
