// A consumer VR setup: three 6-DOF trackers (headset and two hand controllers), each measuring a
// position AND an orientation. Sensors: "head" (on the joint that turns the head), "lhand" and
// "rhand" (on the wrists). Joint names are H-Anim only, so the recipe runs on any skeleton whose
// names have a built-in alias table (CMU, Mixamo, CC, ...) as well as on the default humanoid.
//
// No feet constraints: three trackers say nothing about where the feet are, and fixing them would be
// wrong for any clip in which the subject walks or jumps. No centre-of-mass support either (its
// support polygon needs heel joints, which the CMU skeleton lacks).
//
// The ranking, highest first:
//   1. the head tracker: the headset is the most reliable sensor and it carries the whole body
//      (the root follows it through the spine); a user sees every head error as a camera error;
//   2. both hand trackers: what the user interacts with; they must not pull the head off its tracker
//      when an arm is fully stretched, so they rank below it;
//   then, below everything, a weak attraction to the neutral (standing) posture that fills in what no tracker sees
//   (legs, spine bend), small enough not to fight the trackers.

// Tolerance 2 mm / 0.01 rad: about the trackers' noise; chasing the goal further chases noise.
pose("skullbase", #{ name: "head", priority: 1, goal: sensor("head"), tolerance: 0.002 });
pose("l_wrist", #{ name: "lhand", priority: 2, goal: sensor("lhand"), tolerance: 0.002 });
pose("r_wrist", #{ name: "rhand", priority: 2, goal: sensor("rhand"), tolerance: 0.002 });

// With a pose prior (primo run/eval --prior FILE; see docs/prior.md), what the trackers leave free
// comes from real motion instead, on levels below every tracker: the body root placed at level 3 and
// every joint attracted to the predicted posture. Without --prior this line does nothing.
prior(#{});

posture("neutral", 0.05);
