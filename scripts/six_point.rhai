// A VR full-body tracker setup: six 6-DOF trackers, each measuring a position AND an orientation:
// "head" (headset, on the joint that turns the head), "lhand" and "rhand" (controllers, on the
// wrists), "pelvis" (a waist tracker, on the root) and "lfoot" and "rfoot" (trackers on the ankles).
// H-Anim joint names only, so the recipe runs on the default humanoid and, through the built-in alias
// tables, on CMU, Mixamo, CC and Unreal skeletons.
//
// What it assumes: each tracker sits on the joint it names (use calibrated offsets, set_offset, when
// it does not); the trackers' world frame is the skeleton's; the subject may walk, jump or kneel (no
// floor model, no support polygon: a jump has none).
//
// The ranking, highest first:
//   1. both feet: contact with the ground is what a viewer judges first; a foot that slides or sinks
//      is the most visible artifact of full-body tracking, so no other tracker may move the feet;
//   2. the pelvis: it places the root, which carries everything above the legs; below the feet, so a
//      pelvis tracker that slips on the belt bends the knees instead of dragging the feet;
//   3. the head: the headset is precise, and it orients the spine from the pelvis;
//   4. both hands: the arms have the most freedom and the least influence on the rest, and a hand
//      that cannot reach its controller must not pull the head or the pelvis off their trackers;
//   then, below everything, a weak attraction to the neutral (standing) posture for what no tracker decides (the
//   elbows' swivel, the spine's bend between pelvis and head).
//
// Tolerances of 0.5 mm at the feet (the level that must hold exactly), 2 mm / 0.01 rad
// elsewhere: about a tracker's noise, chasing the goal further chases noise.

pose("l_ankle", #{ name: "lfoot", priority: 1, goal: sensor("lfoot"), tolerance: 0.0005 });
pose("r_ankle", #{ name: "rfoot", priority: 1, goal: sensor("rfoot"), tolerance: 0.0005 });
pose("humanoid_root", #{ name: "pelvis", priority: 2, goal: sensor("pelvis"), tolerance: 0.002 });
pose("skullbase", #{ name: "head", priority: 3, goal: sensor("head"), tolerance: 0.002 });
pose("l_wrist", #{ name: "lhand", priority: 4, goal: sensor("lhand"), tolerance: 0.002 });
pose("r_wrist", #{ name: "rhand", priority: 4, goal: sensor("rhand"), tolerance: 0.002 });

// With a pose prior (primo run/eval --prior FILE; see docs/prior.md), what the trackers leave free
// comes from real motion, on levels below every sensor. Without --prior this line does nothing.
prior(#{});

posture("neutral", 0.05);
