# cts_eval --seed 0 --steps 6000, case_0037: cts_eval case 37 of seed 0: 0.607 m line, orientation turning 0.18 rad, 3 obstacle(s) (sphere, sphere, sphere); task motion alone collides at step 3563
# A case CTS (as the paper prints it) loses: Algorithm 1 finds both rollouts colliding at step 3000 (no solution),
# while gradient projection with a threshold finishes it. Replay: cts_sim doc/eval-case-0037/case_0037.yaml --method M
name: case_0037
description: 'cts_eval case 37 of seed 0: 0.607 m line, orientation turning 0.18 rad, 3 obstacle(s) (sphere, sphere, sphere); task motion alone collides at step 3563'
robot: wam7
steps: 6000
start:
  q: [0.831398838870151, 1.111710248820524, 0.08121139920536594, 1.830828747186607, 0.07918383803418068, 0.19801416226128996, 1.8187508267971946]
goal:
  position: [0.4014684094268609, -0.1139021674619724, 0.34026189758162595]
  rpy: [-3.1217498925342286, -0.25843666282852934, 2.175276235503146]
obstacles:
- shape: sphere
  position: [0.0787281387046805, 0.00237301981941139, 0.585394548698204]
  radius: 0.05520514780934982
- shape: sphere
  position: [0.21459128821429374, -0.16301072589189322, 0.505328537202401]
  radius: 0.06275337568843034
- shape: sphere
  position: [0.515885120943983, -0.0026926383442476692, 0.7404986084729333]
  radius: 0.07390936116731892
cts: {k: 0.01, h_threshold: 0.1, delta: 0.001, lookahead_steps: 1000, dt: 0.002, lookahead: paper, self_motion_stop: threshold}
tolerance: {position: 0.005, orientation: 0.02}
