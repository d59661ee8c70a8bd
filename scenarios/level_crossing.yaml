railcert: 1
campaign: level-crossing
description: >
  A level crossing 80 m ahead of the train, from a Blender scene
  (fixtures/blender/level_crossing.blend, made by fixtures/blender/make_scenes.py):
  the road across the track with its two crossing posts, and a car (4 m/s) or a
  person (1 m/s) crossing it, keyframed in Blender and sampled at every LiDAR
  simulation block (1 ms, the sensor's pose time); 2 crossings x 2 train speeds. The crossing traffic is scored like
  the scenario's own objects (its classes: vehicle, person).
extends: common/branch_line.yaml
requirements:
  REQ-OD-001: A vehicle or person crossing inside the clearance is detected before the braking point plus 20 m.
  REQ-OD-002: Nothing outside the clearance raises an alarm.
parameters: {crossing: car_crossing, speed_kmh: 30}
vary:
  crossing: [car_crossing, person_crossing]
  speed_kmh: [30, 50]
expand: full
seed: 2026
world:
  train: {speed_kmh: "${speed_kmh}", start_s_m: 0}
  duration_s: 6
  scene:
    file: ../fixtures/blender/level_crossing.blend
    collection: "${crossing}"
    at: {s_m: 80, lateral_m: 0}
    align: track
expect:
  - {requirement: REQ-OD-001, rule: detected_before_braking_point, margin_m: 20}
  - {requirement: REQ-OD-002, rule: no_false_alarm}
