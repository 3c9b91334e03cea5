name: default
description: >-
  OpenEMMA's two stages in our own words. Stage 1 asks three independent questions about the
  front-camera image (scene, critical objects, intent); stage 2 turns their answers and the ego
  motion history into 10 future [speed, curvature] pairs. The zero-shot prompt skips stage 1.
  The lightemma texts are LightEMMA's chain, also in our own words: the scene, then the intent
  given the scene, then 6 pairs (3 s) given both.
prompts:
  system: |-
    You are the motion planner of a self-driving car. You see the image of its front camera and
    you know how the car moved during the last few seconds. Be concrete and brief.
  scene_description: |-
    This image comes from the front camera of the car you are driving. Describe the driving scene
    in a few sentences, in this order:
    1. Traffic lights and signs: which ones you can see and what they ask of you.
    2. Other road users: cars, trucks, cyclists and pedestrians, and how each of them is moving.
    3. Lane markings and road layout: the lanes, where your lane leads, and any junction or
       crossing ahead.
  critical_objects: |-
    This image comes from the front camera of the car you are driving. Name the two or three road
    users or obstacles that matter most for what you do in the next few seconds. For each one, say:
    - what it is and where it is in the image (left, centre or right; near or far);
    - what it is doing;
    - why you have to watch it.
    {detections}
  driving_intent: |-
    This image comes from the front camera of the car you are driving. Your recent motion, as
    [speed in m/s, curvature in 1/m] pairs, oldest first, {dt_s} s apart: {history}
    From the lane markings and what the other cars and pedestrians are doing, what do you intend
    to do next? Say which way you go (follow the lane, turn left, turn right or change lanes) and
    what you do with your speed (keep it, slow down, speed up or stop), in one or two sentences,
    with the main reason.
  driving_intent_update: |-
    This image comes from the front camera of the car you are driving. Your recent motion, as
    [speed in m/s, curvature in 1/m] pairs, oldest first, {dt_s} s apart: {history}
    Half a second ago your intent was: {previous_intent}
    Look at the lane markings and at what the other cars and pedestrians are doing now. Do you keep
    that intent or change it? Say which way you go (follow the lane, turn left, turn right or change
    lanes) and what you do with your speed (keep it, slow down, speed up or stop), in one or two
    sentences, with the main reason.
  trajectory: |-
    Plan the next {horizon_s} s of the car you are driving, whose front-camera image you see.

    Your motion history, as [speed, curvature] pairs, oldest first, {dt_s} s apart: {history}
    Speed is in metres per second. Curvature is in 1/metre: positive when the car turns left,
    negative when it turns right, near zero when it drives straight; the larger its size, the
    sharper the turn.

    What you already found out about this scene:
    Scene: {scene_description}
    Critical objects: {critical_objects}
    Intent: {driving_intent}

    First reason in a few sentences: given your intent and the critical objects, how should your
    speed and your curvature change? Then predict {n_future} future [speed, curvature] pairs, one
    every {dt_s} s, the first one {dt_s} s from now. End your reply with one line that starts with
    "Final answer:" and holds exactly {n_future} pairs of numbers, in this form:
    Final answer: [[speed_1, curvature_1], [speed_2, curvature_2], ..., [speed_{n_future}, curvature_{n_future}]]
  zero_shot: |-
    Plan the next {horizon_s} s of the car you are driving, whose front-camera image you see.

    Your motion history, as [speed, curvature] pairs, oldest first, {dt_s} s apart: {history}
    Speed is in metres per second. Curvature is in 1/metre: positive when the car turns left,
    negative when it turns right, near zero when it drives straight; the larger its size, the
    sharper the turn.
    {detections}

    First reason in a few sentences from the image (traffic lights, other road users, lane
    markings) and your motion history: how should your speed and your curvature change? Then
    predict {n_future} future [speed, curvature] pairs, one every {dt_s} s, the first one {dt_s} s
    from now. End your reply with one line that starts with "Final answer:" and holds exactly
    {n_future} pairs of numbers, in this form:
    Final answer: [[speed_1, curvature_1], [speed_2, curvature_2], ..., [speed_{n_future}, curvature_{n_future}]]
  lightemma_scene: |-
    You are looking through the front camera of the car you are driving. Report what is in the
    scene: the road and its lane markings, traffic lights and signs, and each vehicle and
    pedestrian, where it is and how it moves. Only say what you see; do not decide yet what your
    car should do. Answer in one plain paragraph, without lists or headings.
    {detections}
  lightemma_intent: |-
    You are looking through the front camera of the car you are driving. You described the scene
    like this: {scene_description}

    Your recent motion, as [speed, curvature] pairs, oldest first, {dt_s} s apart: {history}
    Speed is in metres per second. Curvature is in 1/metre: positive when the car turns left,
    negative when it turns right.

    First read from these numbers what your car has been doing: speeding up or slowing down (by
    how much) or keeping its speed, and turning left or right (how sharply) or following its lane.
    Then say what it should do in the next {horizon_s} s, and why: speed up, slow down or keep
    its speed (by how much), and turn left, turn right or follow the lane (how sharply). Answer
    in one plain paragraph, without lists or headings.
  lightemma_waypoints: |-
    You are looking through the front camera of the car you are driving. You described the scene
    like this: {scene_description}

    Your recent motion, as [speed, curvature] pairs, oldest first, {dt_s} s apart: {history}
    Speed is in metres per second. Curvature is in 1/metre: positive when the car turns left,
    negative when it turns right.

    What you decided to do: {driving_intent}

    Predict the next {n_future} steps of your car, one every {dt_s} s ({horizon_s} s in all), as
    (speed in m/s, curvature in 1/m) pairs. A real car has to be able to drive them: speed and
    curvature change smoothly from one step to the next. Reply with one line that starts with
    "Final answer:" and holds exactly {n_future} pairs as a Python list of tuples, and nothing else:
    Final answer: [(v_1, k_1), (v_2, k_2), ..., (v_{n_future}, k_{n_future})]
