// Four position markers on the right side of the body, as in the clarinet study without the
// instrument: "head" (on the joint that turns the head), "rsho" (right shoulder), "rhip" (right hip)
// and "rkne" (right knee). Positions only: no orientations. H-Anim names only, so the recipe runs
// on the CMU skeleton through the built-in aliases.
//
// No feet constraints (the clip may walk or jump) and no centre-of-mass support (the CMU skeleton has
// no heel joints to build the support polygon from).
//
// The ranking, highest first:
//   1. the right hip: the marker nearest the root, it places the pelvis, which carries everything;
//   2. the right shoulder and the right knee: they orient the trunk and the thigh from the pelvis;
//   3. the head: at the end of the longest chain, the least informative about the rest of the body;
//   then, below everything, a weak attraction to the neutral (standing) posture for the unsensed left side.

position("r_hip", #{ name: "hip", priority: 1, goal: sensor("rhip"), tolerance: 0.002 });
position("r_shoulder", #{ name: "shoulder", priority: 2, goal: sensor("rsho"), tolerance: 0.002 });
position("r_knee", #{ name: "knee", priority: 2, goal: sensor("rkne"), tolerance: 0.002 });
position("skullbase", #{ name: "head", priority: 3, goal: sensor("head"), tolerance: 0.002 });

// With a pose prior (primo run/eval --prior FILE; see docs/prior.md), what the trackers leave free
// comes from real motion, on levels below every sensor. Without --prior this line does nothing.
// free_spread: 15: with these four markers the joints no sensor depends on are both arms and the
// left leg. Trunk markers say little about the arms, so the neighbours disagree there, and a joint
// set to their blend jumps with it; each free joint takes the prediction in full only where the
// neighbours agree within about 15 degrees (docs/prior.md, section j).
// mirror: true: the prior also searches its clips' mirror images, so motion the database holds on
// the left side serves these right-side markers too; on the corpus the feet then skate less than
// without a prior on every subject, at the same error (docs/prior.md, "Mirror images").
prior(#{ free_spread: 15, mirror: true });

posture("neutral", 0.05);
