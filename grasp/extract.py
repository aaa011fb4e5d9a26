"""Grasp extraction for detection boxes: crop, per-shape fit, depth, camera and robot frames.

`extract_grasp` never raises on bad input data (an empty, degenerate,
non-finite or out-of-image box, an image of the wrong shape, an OpenCV
error on a strange crop): it returns `Grasp.failed(shape, reason)`. Only
programming errors (an unknown shape name, a camera that is not a
`CameraIntrinsics`) raise.

Meaning of `ok` and `reason`: `ok` is about the 2-D grasp. A grasp found in
pixels stays ok when depth is missing or unusable; `reason` then carries a
note ("depth: ..."; "no camera intrinsics: ..." when depth came without a
camera). With `GraspParams.note_method` it also says which non-paper
candidate won. Several notes are joined with "; ". A missing depth frame
(None) is not an issue: depth fields stay None, reason None.

`quality` is the fitted outline's score (`ShapeFit.score`) clipped to 0..1,
on ok grasps and on those refused after the fit (`GraspParams.min_quality`:
"doubtful fit: ..."); None where nothing was fitted. The README ("Grasp
quality") measures what refusing below 0.4 / 0.5 buys per shape.

Steps: validate the box (pixel-edge convention, `box_pixel_edges`), refuse a
box touching the image border ("cut off by the image border",
`reject_cut_off`, `border_margin_px`), for irregular and square dishes correct the box by that
shape's box refiner (`irregular_box_refiner_model`, `square_box_refiner_model`) and refuse it again
if the corrected box touches the border, crop with a margin (a view, no copy, when possible), downscale big
crops to `work_px`, fit the shape (`edgegrasp.grasp.shapes`), map back to
full-image pixels, then depth (`params.depth_mode`: the top surface of the
dish where the jaws close), camera XYZ (`CameraIntrinsics.deproject`) and
robot XYZ (`cam_to_robot`).

Tuning (GraspParams defaults), on `scripts/bench_grasp.py` over synthetic
scenes (seeds 1000-1299, 416 px, ~810 whole dishes, truth boxes; px = p95 of
the distance to the nearest valid grasp point, all shapes):

- The paper's candidates alone (Hough / Otsu / closed-contour paths, gray
  Canny with thresholds from the Otsu contrast): many wrong outlines on
  textured tables and next to neighbours: p95 ~20 px, ok 0.88.
- Scoring candidates (edge support minus box misfit) and adding mask
  candidates: p95 13.9; Canny on the colour crop (strongest channel):
  p95 10.7, ok 0.96 (red bowls on brown wood have colour contrast only).
- Support counted only where the image gradient runs along the outline's
  normal (`support_angle_deg` 25): square p95 11.8 -> 4.5.
- Outer-concentric and box-inscribed candidates (rims outside wells and
  sauce; outlines with an invisible side): ellipse p95 7.9 -> 1.9.
- Support on a weaker Canny map (`support_canny_scale` 1.0 / 0.5 / 0.35):
  p95 6.7 / 6.5 / 5.7 on 150 scenes; 0.35 kept.
- `canny_auto_high` 0.2 / 0.3 / 0.5: p95 15.6 / 16.1 / 14.3 at the time;
  0.5 kept. `work_px` 0 / 96 / 80 / 64: 96 keeps the accuracy of full
  resolution within noise and is 10-25 % faster than 0.
- Irregular: a long-parallel-edge hull (chopsticks) and `irregular_area_weight`
  0.3 -> 0.6: irregular p95 15.9 -> 12.2 (the hardest class: thin sticks lying
  across other dishes, fish tails in shadow).
- `border_margin_px` 2: with boxes jittered +-2 px every cut dish is still
  refused (1 px let 34 of 248 through).
- Tried and dropped: a harmonic (n-fold Fourier) polygon yaw (median yaw error
  0.5 -> 1.1 deg on real outlines), a thresholded-gradient support map instead
  of the second Canny (no faster, p95 worse).

Speed and accuracy pass (seeds 5000-5299, checked on 1000-1299; CPU ms per
detection, median, `--cv-threads 1`, on 2 cores shared with a training run, so
only ratios of interleaved runs mean anything; px = median / p95, all shapes):

- Bug fix: the support's orientation check indexed the HxWx3 colour gradients
  as HxW and compared raw gradients with a cosine (it passed almost anything).
  With the unit gradient of the strongest channel at the sample pixel: square
  p95 6.3 -> 3.8, all p95 5.8 -> 4.7.
- Shared maps: one blur (`blur_ksize` 7, the same pixels as OpenCV's 9 for
  sigma 1.2), one per-channel Sobel whose strongest channel feeds both Canny
  maps (identical to colour Canny) and the orientation check, a dilation for
  the near-edge map, the colour mask from a 64x8 histogram and its back
  projection, lazy gray, depth statistics on the raw integer units with
  partial-sort medians, no default-params construction per call: ~0.8x.
- Batched, vectorised scoring (all candidates of one kind in one support
  lookup via cv2.remap; outline samples, extents and areas of all polygons in
  one pass; side snapping of all rectangles in one pass; closed-form Kasa and
  line fits): ~0.75x; same errors.
- Circles: HoughCircles on the edge map downscaled to `circle_hough_px` 48
  (p95 3.7 -> 3.3; 40 since session 28), the inscribed circle scored with the Hough circles, no
  mask-outline candidates (`circle_mask_outlines`: never changed median/p95):
  circle ~0.6x.
- Squares: Hough at 1 deg (`hough_theta_deg`; p95 3.8 / 5.3 -> 4.2 / 4.4 on
  seeds 5000 / 1000), Otsu-outline rectangle dropped (`square_mask_outlines`;
  never won). Ellipses: 3 edge chains (`ellipse_max_chains`, same errors),
  no Otsu-outline fit. Vertex-only contours where outlines are sampled,
  hulled or boxed (same polygons).
- Irregular: hull of the Canny edge chains instead of the paper's short
  HoughLinesP segments (`irregular_hull_source`; the same outline for a tenth
  of the time), long-edge Hough skipped when no long edge shows; a band along
  a box diagonal (the box centre) when no outline fits the box
  (`irregular_stick_score` 0.1): irregular p95 11.1 / 11.7 -> 6.3 / 6.9 px,
  median 1.01 / 1.41 -> 0.84 / 1.05. With boxes jittered +-2 px its p95 is
  10.0 -> 6.4 but its median 1.1 -> 1.5 (jittered boxes fit worse, so the band
  is taken more often).
- Total (bench, 60 scenes, 3 interleaved pairs): 3.3 -> 1.4 ms per detection
  (0.43x; circle 0.34x, square 0.29x, polygon 0.50x, ellipse 0.50x, irregular
  0.47x); 300 scenes px 0.60 / 5.84 -> 0.55 / 4.87, 3-D median 1.33 -> 1.33 mm.
- Tried and dropped: `work_px` 80 / 64 / 48 (only 5 / 12 / 19 % faster: the
  cost is mostly per OpenCV / numpy call, not per pixel; irregular and polygon
  lose accuracy), INTER_LINEAR or box + linear downscaling (5x faster resize,
  square and irregular medians worse), crop margin 0.08 (4 %, polygon ok
  lower), Hough at 1 deg for irregular outlines or 1.5-2 deg for long edges
  (irregular medians worse), an AND of the weak Canny with the strong
  threshold instead of the second Canny, early acceptance at 0.8, long-edge
  prechecks on chain elongation or approxPolyDP (they missed long edges).

Compiled-kernel pass (`edgegrasp.grasp.kernels`, numba; seeds 5000-5299,
800 detections, each timed interleaved with the previous code in one
process, fastest of 3; ratios only, the machine's speed drifts by up to 1.5x
within minutes):

- Outline support (nearest-pixel lookups of the near map and the gradient,
  no float maps), polyline samples, box misfit, radial peaks, circle
  refinement, ellipse samples, the colour mask, the Otsu contrast, square
  corners and side snapping and the strongest-channel gradient (on
  contiguous planes) as loops: the same grasps on all 800 detections; median
  1.17 -> 0.87 ms.
- Ellipses by cv2.fitEllipseDirect instead of cv2.fitEllipse (3-4x faster on
  a few hundred points): ellipse px 0.358 / 2.27 -> 0.391 / 1.98 (seeds
  1000-1299: 0.308 / 1.88 -> 0.327 / 1.91). Hulls of int32 pixel points.
- Total: 1.17 -> 0.82 ms median (0.70x; circle 0.69x, square 0.68x, polygon
  0.71x, ellipse 0.66x, irregular 0.75x). The numpy forms of the kernels
  (installs without numba) take 1.5x the compiled time
  (`bench_grasp.py --compare-numpy`).
- Tried and dropped: a Gaussian prefilter and INTER_LINEAR instead of
  INTER_AREA (0.94x, square p95 4.22 -> 5.08), the long-edge Hough on the
  edges of the dominant orientation only (irregular p95 6.27 -> 7.37) or on
  the box only (no faster), `work_px` 80 (0.93x, irregular p95 7.02),
  chopstick taper (trapezoid bands as candidates, trapezoids fitted to the
  outer edges in the band, long edges extended to the box: irregular p95
  6.27 -> 6.74-7.65), `irregular_stick_score` 0.25 (p95 6.00 on seeds 5000
  but the median on 1000 1.05 -> 1.39), numba versions of the area resize and
  of the colour Sobel (no faster than OpenCV's). For the irregular outlines
  nothing fits (fish dishes in scales, sticks across dishes): a band only when
  it beats the hulls by a margin (p95 6.01-6.82 over margins 0.1-0.3, not
  monotonic), the "nothing fits" test without the area term (6.01-7.05), the
  band cut to the best hull or the candidate nearest the median centroid
  (7.6-10.7), cv2.grabCut in the box (median 0.84 -> 0.83, p95 10.8-14).

Held out. Everything above was tuned on seeds 1000-1299 and 5000-5299, and
the irregular figures flatter the code there: on 300 scenes from each of
seeds 3000, 9000 and 11000, never used to choose a value, irregular p95 is
7.66 / 6.93 / 6.66 (pooled 7.29, median 1.21; seeds 5000: 6.27); the other
shapes keep their targets (pooled p95 circle 3.03, square 3.42, polygon 3.62,
ellipse 4.22). `bench_grasp.py --seed 3000,9000,11000` gives these. Of the
pooled irregular misses (> 6 px, tuning and held-out ranges together, 106 of
1157) 75 are the band fallback, which grasps the box centre: a chopstick
pair's hull centroid lies 0.026-0.050 of the box diagonal from it toward the
thick end, a fish's toward the tail fan. Tried on seeds 1000 / 5000 / 7000
and kept only if the held-out ranges agreed (none did):

- A stick-pair trapezoid as a candidate (the crop sampled on a strip along
  the band's diagonal, stick pixels by colour distance to the strip's outer
  columns, both outer edges fitted by lines): on a plain table it finds the
  thick end (1-2 px), and with dishes that fill their box scored without the
  area term, p95 on 1000 / 5000 / 7000 went 6.89 / 6.27 / 6.24 -> 6.63 /
  5.97 / 6.09, but held out 7.66 / 6.93 / 6.66 -> 8.32 / 7.08 / 6.50
  (trapezoid alone 7.77 / 7.08 / 6.70; the no-area scoring alone 8.21 /
  6.93 / 6.31). The taper is 1-2 px of width at 416 px; strips across
  textured tables and dish rims mislead it.
- The thick end from colour mass or spread in that strip: right for 74-81 %
  of the pairs (a wrong side costs ~11 px, the box centre ~6).
- Scoring mask candidates on their own contours instead of their hulls, or
  asking several candidates to agree before the box-centre fallback: worse
  or no better already on 1000 / 5000 / 7000. A limit on a hull centroid's
  distance from the box centre (0.06-0.12 of the diagonal; the truth never
  exceeds 0.062) with area weights 0-0.6, alone or with the no-area scoring of
  dishes that fill their box: held-out pooled p95 7.29 -> 7.29-8.2 (fewer
  misses over 6 px in some, 72 -> 61 of 679, but larger ones).

Centroid network (`edgegrasp.grasp.centroid_net`, `irregular_centroid_model`
"shipped"; trained on scenes from seeds 100000-109999 plus one random
irregular dish drawn on each, so on none of the benchmark's ranges). Offline,
on the irregular dishes of the held-out ranges, the network alone has median /
p95 0.60 / 4.65 px (hull centroid: 1.21 / 7.29), and on 1000 / 5000 / 7000
0.61 / 4.82 (0.82 / 6.75). It is asked only when the fitted hull is doubtful,
and its answer replaces the hull's centroid only when the two disagree,
because a clean outline is right on any dish while the network knows only what
it was trained on. Both settings were chosen on 1000 / 5000 / 7000:

- `irregular_centroid_below` (hull score under which the network is asked) 0.5
  / 0.7 / always and `irregular_centroid_agree` 0 / 0.015 / 0.025 / 0.03 of
  the box diagonal: p95 4.63 / 4.69 / 5.23 / 5.67 (below 0.5), 4.62 / 4.69 /
  5.24 / 5.71 (0.7), 4.82 / 4.70 / 5.25 / 5.71 (always), medians 0.61-0.66.
  0.5 and 0.015 kept: the paper's hull centroid stays for two thirds of the
  dishes.
- A first network trained on the catalogue's dishes only was 2.5-4.2 px off
  the centroid of the drawn leaves in tests/grasp (hull: 0.1-0.2 px); with
  random blobs, leaves, teardrops and polygons drawn into the training scenes
  0.2-0.6 px. Random straight sticks (uniform and tapered, single and in
  pairs) were added after it put a uniform drawn stick's centroid 3.8 px
  toward one end (the catalogue's chopsticks always taper): 0.36 px.
- Held out (`bench_grasp.py --seed 3000,9000,11000`; seen while comparing,
  never used to choose): irregular px median / p95 1.21 / 7.29 -> 0.70 / 5.17
  (dishes over 6 px 72 -> 29 of 679), all shapes p95 5.36 -> 3.89, irregular
  3-D median 2.31 -> 1.47 mm; with boxes jittered +-2 px irregular 0.82 /
  5.62.
- Cost: the network runs in about 0.2 ms (0.08 ms for the input maps, 0.12 ms
  of inference, timed alone) per call (input maps in a compiled kernel,
  `kernels.centroid_maps`, then onnxruntime on one thread); the default asks
  it for about three quarters of the irregular dishes; irregular median time
  0.92 -> 1.23 ms on seeds 5000 (all shapes 0.87 -> 0.98 ms; interleaved in
  one run, `--compare '{"irregular_centroid_model": ""}'`).
- Tried and dropped: a network for the detector's boxes. With the embedded
  detector's boxes (`bench_grasp.py --model weights/yolo-gs-synth_int8.onnx`,
  held out) 44 of 205 irregular dishes on seeds 5000 are over 6 px; 40 of
  those are within 6 px with the truth box: the detector's boxes on
  chopsticks, spoons and fish (IoU 0.55-0.88) are off by 0.04-0.22 of the
  diagonal. A network with its input cut from the frame instead of the work
  crop (whose margin, a tenth of the box's short side, hides what a short box
  misses), a 0.25 margin, trained on 8000 scenes with the truth box, two
  jittered boxes, one with sides moved by a normal error of 0.05 of the
  diagonal and the detector's own box (30 epochs): held-out irregular with
  detector boxes 1.38 / 15.4 -> 1.39 / 13.7 px, but with truth boxes 0.70 /
  5.17 -> 0.85 / 6.64 (validation 0.51 / 3.14 -> 0.59 / 4.61). A wider crop
  for irregular boxes alone (margin 0.12 / 0.2 of the long side): detector
  boxes p95 12.4 -> 11.7 / 11.9 on seeds 5000, truth boxes 3.5 -> 4.3 / 4.7.
  The tail with detector boxes is the detector's to fix.
- Tried and dropped: a half-width network (`train_grasp_centroid.py --width
  0.5`, channels 8 / 12 / 16 / 24) with the input resized in two area steps
  (the whole factor first): inference 0.65x (100 against 154 us timed alone)
  but validation 0.51 / 3.14 -> 0.58 / 3.89 px; the whole network costs
  about 0.1 ms of the median.

Second speed pass (each detection timed interleaved with the previous code in
one process, fastest of 3; held out 3000 / 9000 / 11000, 2436 detections):
(Every interleaved ratio in these notes was measured with the new code always
running second, which finds the crop warm: identical settings measure 0.97x that
way with the fastest of 3, 0.92x with one run. Read the ratios as about 3 %
flattering to the change. Since session 16, `bench_grasp.py --compare`
alternates the order.)

- The blur by cv2.sepFilter2D with the Gaussian kernel instead of
  cv2.GaussianBlur, whose bit-exact 8-bit path takes 2.5-3x as long on a
  work crop (at most one grey level apart, on ~2 % of the pixels): 0.97x.
- `work_px_slack` 1.2: boxes up to 115 px are fitted unscaled (the area
  resize of a crop a little over `work_px` cost more than its extra pixels):
  0.97x.
- Together: 1.16 -> 1.09 ms median (0.94x; polygon 0.90x, square 0.93x,
  circle 0.95x, irregular 0.97x, ellipse 0.98x); px all shapes 0.492 / 3.89
  -> 0.492 / 3.90, but squares, whose side fits flip on small changes of the
  edge map, 0.77 / 3.42 -> 0.80 / 3.84 (dishes over 6 px 2 -> 10 of 287,
  failures 5 -> 2; seeds 5000: p95 4.22 -> 5.02).
- Tried and dropped: area resizing, Canny with both threshold pairs in one
  pass (identical maps) and the strongest-channel Sobel on the interleaved
  colour crop as numba loops (1.3-1.9x slower than OpenCV's); the centroid
  network quantized to INT8 (onnxruntime static QDQ, per channel: 188
  against 146 us per call, slower on these small convolutions); asking it
  only below a hull score of 0.3 or 0.2 instead of 0.5 (irregular time 0.96x
  / 0.93x, px p95 on 1000 / 5000 / 7000 4.70 -> 4.78 / 5.11).

Third speed pass (interleaved in one process against the numpy forms of the
two new kernels, fastest of 3):

- cv2.resize's INTER_AREA at a non-integer factor is a generic loop: 130-300
  us per work crop, on 44 % of the detections (9 % of all extraction time).
  `kernels.area_resize` applies OpenCV's own weights separably, each output
  row first as a weighted sum of whole source rows (contiguous, vectorised),
  then each pixel along the row: 2.3-4x faster, within one grey level of
  OpenCV on fewer than 1e-3 of the pixels. (The numba area resize tried in
  the second pass, per output pixel in both directions, was slower.) Also
  for the circle Hough's edge map and the centroid network's input.
- `kernels.near_surface`: top_surface_depth's order statistics in one loop
  (7 against 21 us on a 40 x 40 mask).
- Together: held out 1.023 -> 0.950 ms (0.93x; square 0.91x, polygon 0.95x,
  circle 0.96x, irregular and ellipse 0.97x); seeds 5000 1.057 -> 0.983.
  Accuracy unchanged (99 % of grasps identical; 6 irregular dishes of 240 on
  seeds 5000 moved by the network's input a grey level apart).
- Measured, not changed: a detection's first run is ~1.1x its fastest of 3
  back-to-back (`bench_grasp.py` ms_first_med), about evenly over the shapes
  and inside the fitters, not the crop or the depth; running the detections
  grouped by shape recovers only a few per cent of it. `hough_theta_deg` 2 for
  squares: squares 0.87x (first runs), held-out squares 0.80 / 3.84 -> 0.74 /
  3.46 px but seeds 5000 0.66 / 5.02 -> 0.84 / 4.20 and yaw p95 on 1000
  1.01 -> 1.62 deg: all shapes only 0.99x, kept at 1. One symmetry instead of
  two in the centroid network would halve its 147 us but costs validation p95
  3.14 -> 3.40 px (grasp-centroid.json), with irregular p95 held out at 5.37.

Detector boxes (session 11, `bench_grasp.py --model weights/yolo-gs-synth_int8.onnx`):

- Cut dishes behind short boxes: a square's fitted rectangle (turned squares
  are fitted whole from their visible sides) that reaches more than
  `square_cut_overshoot_px` past the image refuses the grasp as cut off.
  Held out 583 -> 591 of 622 cut dishes refused, whole dishes unchanged. Only
  squares: circles and ellipses stay inside their box (the cut ones reached at
  most -1.2 px past the image), a polygon's minimum-area rectangle has corners
  outside the dish (whole hexagons near the border reached 13-28 px past it),
  and one whole irregular hull reached 10.8 px past it.
- The irregular tail with detector boxes is the boxes' (seeds 5000 + 1000:
  chopsticks 41 of 93 over 6 px against their truth boxes' 2.2 / 7.1 median
  / p95; box IoU median 0.78, short and long on either end alike). Tried:
  every irregular box grown 10 / 20 % (over-6 count 75 -> 88 / 89), box_weight
  0.5 / 1 / 1.5 (median 1.43 -> 1.30-1.31, p95 13.3 -> 12.6-13.0, truth-box
  p95 4.36 -> 4.83 / 4.36 / 4.35): nothing that moves the tail.

Pale rims behind short boxes (session 14, the default detector's INT8 boxes,
`bench_grasp.py --model weights/yolo-gs-relu-synth_int8.onnx`):

- Of the ellipses over 6 px with detector boxes on seeds 5000 + 1000, 11 of 16
  were within 6 px with their truth box, 7 of them sauce boats: a pale rim on
  a pale table around a dark sauce well. The detector's box ends 1-5 px inside
  the faint rim, so the fitter's concentric search (which looked only at the
  strong Canny edges inside the box) never saw the rim, and the rim ellipse,
  overhanging the short box, lost to the well's. Now the concentric search
  looks at the weak Canny map of the whole crop and an ellipse may overhang
  the box by `ellipse_overhang_frac` (0.03 of the short side) at no cost:
  detector boxes, seeds 5000 + 1000, ellipse p95 7.59 -> 3.67 px (0.03 alone:
  6.51; with 0.05: 3.43 but truth boxes 1.92); truth boxes 1.99 -> 1.81.
  Held out (3000 / 9000 / 11000): detector boxes 0.515 / 6.92 -> 0.461 / 5.45,
  truth boxes 0.413 / 4.27 -> 0.404 / 4.25. No slower (ellipses 0.97x,
  interleaved, seeds 5000).
- Tried for squares, not kept: the same weak-edge points for the outer
  straight edges and the side snapping, and an overhang of 0.03: detector
  boxes p95 8.63 -> 6.47 but truth boxes 4.15 -> 4.88, and 1.25x the time.

Box voting (session 14, `edgegrasp.runtime.nms.BOX_VOTE_IOU`): the detector's
kept boxes become the score-weighted mean of the anchors' boxes they
overlap by IoU 0.65 or more. With the default's INT8 boxes, held out, px
median / p95: circle 0.47 / 3.74 -> 0.45 / 3.56, square 0.85 / 6.79 -> 0.79 /
6.32, polygon 0.66 / 4.10 -> 0.67 / 4.00, ellipse 0.46 / 5.45 -> 0.47 / 5.70,
irregular 1.35 / 11.9 -> 1.29 / 11.2, all 0.68 / 6.78 -> 0.67 / 6.10; cut dishes
refused 612 of 626 -> 619 of 625 (seeds 5000 + 1000: all 7.33 -> 6.39 px p95).
With these boxes the squares' side snapping on the weak edges (box + 2 px) again
helped the tuning seeds (square p95 6.86 -> 6.13, truth boxes 4.15 either way)
but not the held-out ones (6.32 -> 6.60; truth boxes 3.84 -> 3.68): not kept.
Nor growing an irregular dish's box (0.1 / 0.2 of its long side, up to 3
times) on the sides where the fitted hull reached the crop's edge: seeds
5000 + 1000 irregular p95 11.1 -> 11.0 / 11.2 (the hulls are built from the
edges inside the box, so a short box seldom shows that way). Nor a square
candidate inscribed in the box with the side ratio of another candidate (near
45 deg the box gives only the sum of the sides, and the inscribed rectangle
assumes a square: long towel dishes at 40-50 deg miss by 20-45 px): truth boxes
held out 3.84 -> 3.60, but detector boxes 6.32 -> 6.73 (seeds 5000 + 1000:
6.86 -> 6.64, truth 4.15 either way).

How far box fixes on the grasp side can go (session 15, the default's INT8
boxes, irregular dishes over 6 px, detector box / truth box, of n): seeds
5000 + 1000 chopsticks 40 / 8 of 94 (box IoU median 0.79), fish 8 / 1 of 55,
spoons 7 / 0 of 135; held out chopsticks 47 / 21 of 136, fish 12 / 4 of 77,
spoons 11 / 1 of 158, 74 of 597 in all. Giving the chopsticks alone their truth
box would bring irregular p95 only to 6.17 (5000 + 1000) and 7.27 (held out),
and the union of their detector and truth boxes (a perfect growth of short
boxes, none of long ones) to 7.62 and 8.92. So the 6 px p95 with detector
boxes needs better boxes from the detector for spoons and fish too, and
better centroids on the chopsticks whose truth box already misses (taper:
the thick end is 1-2 px wider at 416 px). Tried, not kept:

- Growing a stick's box along its edges: when one of the long straight edges
  that cross the box near a diagonal (the stick's slant, parallel within 3
  deg, within 6 % of the diagonal of each other) reaches within 2 work px of
  a box end, search a crop reaching 0.35 of the long side past the box (at
  160 work px, the detection box's Canny thresholds) for two distinct edges
  that run past it, grow the box to where the second one ends and fit again.
  Without a check on the pixels past the box, table seams, wood grain and a
  second stick grow boxes that were right (one box by 40 px): 5000 + 1000
  detector boxes 11.1 -> 11.0, truth 4.71 -> 4.78, held out 11.2 -> 10.4 /
  5.37 -> 5.43. With the strip across the stick compared past the box against
  inside it (the steadier half of its lateral positions, where the stick
  keeps its colour): 11.1 -> 11.0 / 4.71 -> 4.70, held out 11.2 -> 10.8 / 5.37
  -> 5.37. Irregular time 1.22x and all shapes 1.06x (seeds 5000, fastest of
  3, interleaved; median 0.98 -> 1.05 ms) for at most 0.4 px of p95.
- Squares: each of the best candidates also with every side moved to its
  best-supported offset within 3 (or 5) px: seeds 5000 + 1000 detector boxes
  p95 6.86 -> 6.83, median 0.83 -> 0.87, truth 4.15 -> 4.02, 1.3x the square
  time.
- The long-edge hull left out (`irregular_long_precheck` 1e9): irregular 0.87x
  the time, truth boxes 4.71 -> 4.80 (5000 + 1000) but 5.37 -> 4.82 held out,
  detector boxes 11.1 -> 11.1 and held out 11.2 -> 11.6. The long-edge Hough on
  a 2x2 max-pooled edge map: 0.86x, held out truth 5.37 -> 6.09. On the pixels
  of edge chains at least 0.1 / 0.2 of the long-edge length: held out truth
  5.37 -> 5.17 / 5.18 but no faster (HoughLinesP costs ~0.6 us per edge pixel
  at 1 deg, and the chains it drops hold few pixels). An early acceptance of
  the edge-chain hull at a score of 0.6 / 0.7: no faster (p95 unchanged,
  medians within 0.01 px).

Sticks traced past the box (session 18, prototypes outside the package; the default's INT8 boxes on the
94 whole chopsticks of seeds 5000 + 1000: 40 over 6 px with the detector's box, 8 with the truth box).
The worst misses are sticks lying across a bowl, whose box snaps to the bowl (IoU 0.5-0.7, 15-29 px),
and dark sticks on a dark table, whose box covers only the part over a pale dish. Each prototype found
the pair in the box grown by 0.8 of its long side: straight lines at least 0.3 of the long side that
cross the box for 0.3 of its diagonal, parallel within 4-5 deg and within 0.12-0.15 of the diagonal of
the longest; the pair's extent became the box, and the fit ran again. Over 6 px, detector / truth box:
- Canny lines and session 15's row profile walked outward (gaps up to 8 px): 40 -> 46 / 8 -> 35.
- Canny lines, their own extent: 40 -> 34 (box IoU median 0.79 -> 0.885) / 8 -> 22. Check-cloth and
  wood-grain lines join the group and carry the box 50-200 px away.
- Lines on a thin-bar map instead (colour top-hat and black-hat, 9 px ellipse, over half the box's
  97th percentile): 40 -> 30 / 8 -> 29. Wood grain is thin bars too, and a dark stick on a dark table
  shows only where it crosses a dish, so the box shrinks to that part.
None can replace a right box, and a test of when the box is wrong is what session 15's growth lacked
too. The boxes are not INT8's: FP32 boxes give 38 over 6 px (IoU median 0.790 against 0.792), and the
SiLU yolo-gs-synth's 40 of 90, 28 of them the same dishes (box IoU correlation 0.79 over the pairs),
so fusing the two shipped models' boxes would not reach them either. Nor is a right box among the
candidates before NMS: on these 94 the best candidate of the class has IoU median 0.864 but the
best-scored 0.786. On ten of the worst twelve (14-29 px) the eight best-scored candidates lie at IoU
0.40-0.75; the other two already have boxes at IoU 0.85-0.86 and miss in the fit.

Box refiner (session 20, `edgegrasp.grasp.box_refiner`, `irregular_box_refiner_model`): what sessions 15 and 18
could not do from edges, a network trained on the detector's own boxes does from the pixels around
the box. Detector boxes, irregular p95 with the refined box, paired against the box as given: seeds
5000 + 1000 10.9 -> 6.92 px, held out 11.5 -> 7.54, all eight ranges 11.2 -> 7.67 (-5.13 to -1.89);
truth boxes get worse (eight ranges 4.80 -> 6.07, +0.51 to +1.83), since a right box is moved by a
pixel or so. The fit in the refined box beat the refiner's own centroid (8.93) and a second pass
(8.55); keeping the given box unless a side moved by 3 % / 6 % of the diagonal: 6.92 / 7.04 with
worse medians. Irregular time 1.25 -> 2.06 ms median, all shapes 1.10x (seed 5000, `--repeat 3`).
The README ("Box refiners") has the tables.

Class input, second pass, refiner's point (session 22): the irregular refiner now takes the detector's
class (`class_name`, `box_refiner_class`): a box over chopsticks across a fish dish is one crop for two
detections. Alone it moved nothing in the grasp code (pooled detector-box p95 7.72 -> 8.07). With it,
its centroid became the better grasp point where the fit doubts (`irregular_refiner_point_below` 0.8:
a fit that scores 0.8 or more keeps its point, since on drawn leaves unlike the generator's the
centroid was 4-5 px off and the fit 0.2), and a second pass from its own answer when the first moved a
side by more than 2 grid cells helps (`irregular_second_pass_cells`: a chopstick pair's truth box can
reach past the first input region). Irregular p95 with detector boxes: held out 7.70 -> 6.88, pooled
7.72 -> 6.60 (-2.37 to -0.32); truth boxes 5.93 -> 6.05. With session 21's refiner both rules made it
worse. README ("Box refiners") has the alternatives.

Centroid over the crop's symmetries (session 23): the refiner was trained on all eight mirrors and
quarter turns of its crops, and the mean of its answers to them, each turned back, errs less than one
answer (validation centroid p95 9.12 -> 8.15 px). Where its centroid becomes the grasp point, the half
turn runs too, and the other six only when those two are more than `irregular_refiner_point_agree_px`
(1.5) apart: 30 % of the validation dishes, about 3 runs more per such dish. Irregular p95 with
detector boxes: held out 6.88 -> 5.79, pooled 6.60 -> 6.02 (-1.07 to +0.01); truth boxes 6.05 -> 5.55.
Averaging the box too (`irregular_refiner_symmetries`) bought 0.14 px for eight runs per pass. Frame
time 1.03-1.04x. The refiner retrained for 40 epochs (same data; its loss was still falling at 20)
then took irregular p95 to 5.40 held out and 5.14 pooled (-1.54 to -0.28), truth boxes 4.82.

Stick network (session 24, `irregular_stick_model`, `edgegrasp.grasp.stick_net`): chopsticks were
most of what the refiners left (49 of 370 pairs over 6 px with the detector's boxes, 47 with truth
boxes): their hull centroid hangs on 1-3 px of taper and on both ends. A network reads a 32 x 160
strip along the pair through the current point and gives the centroid; pooled irregular p95 with
detector boxes 5.14 -> 3.51 (-2.32 to -1.01), truth boxes 4.82 -> 2.67, fresh ranges (13000-28000,
never used before) 6.22 -> 4.09. README ("Stick network") and the model card have the rest. Tried
first in the same session, not kept (chopsticks of the eight ranges, detector boxes, over 6 px 49):
- Edge traces along the strip past the box: signed gradients and colours just inside each outer edge
  walked outward, stopping after 3 misses, under-traced where a stick crosses a dish (the polarity
  flips; 169 over 6 px); Canny edges that run along the axis, near the two outer-edge lines fitted in
  the middle fifth and refitted as the trace goes (83; median 2.37 -> 2.02, but check-cloth and
  grain lines carried traces on). Taking only the part past the refined box (its ends moved out by
  more than 2-10 px, at most 0.2-1 of its length): 57-61.
- The taper measured: the outer edges' separation near both ends of the refined box's extent, and
  the trapezoid's centroid: median 2.37 -> 1.75, but 80 over 6 px (neighbouring edges taken for the
  outer ones); within 3 px of the fit's width, found on 219 pairs only; the mean with the point
  where the two agree within 2-8 px: 45-52.
- Boxes grown 1.15-1.5x before the refiner (the fresh ranges' 224 pairs, 43 over 6 px): 39 / 36 / 56
  over 6 px, and 6 / 20 / 40 more pairs refused at the border.

Square box refiner (session 21, `square_box_refiner_model`): the same network trained on squares.
Detector boxes, square median / p95: held out 0.90 / 6.16 -> 0.80 / 5.70, all eight ranges 0.87 /
6.24 -> 0.80 / 5.90 (p95 change -1.68 to +0.34); truth boxes worse (eight ranges 4.22 -> 4.91).
Per dish it fixes squares with a side 10-25 px off and breaks about as many whose box it hardly moves
(the fit flips between a bowl's lip and its outer edge). Squares 1.67x the time, all shapes 1.06-1.13x.
Near the border (`box_refiner_border_px` 8) the given box is fitted unless the refined box reaches the
border: the refiners never saw a cut dish, and on one they answer a smaller whole dish, which let 9
more cut squares (large plates) past the border and overshoot checks over the eight ranges.

Squares with detector boxes, judged on the paired interval (session 16). Pooled over the 2,400 scenes
of seeds 5000, 1000, 3000, 9000, 11000, 20000, 22000 and 24000, `bench_grasp.py --shapes square
--compare ...` gives the 95 % interval of B's p95 minus A's over resampled scenes. With the default's
INT8 boxes, square p95 is 6.60 px (5.48 to 7.49); 42 of 743 squares are over 6 px, 13 of them over 6
with their truth box too. Many of the other 29 have box IoU 0.88-0.97: square bowls whose fit moves
onto the inner edge of the lip, or along an edge, after a 1-3 px box error. With the truth box, the
rectangle inscribed in the box wins at 0.95-1.0 support. With the detector's box it drops to about 0.6,
and its snapped version lands on the lip's strong inner edge. The detector's square boxes have no side
bias to correct (median under 0.3 px per side). Tried, none kept (detector / truth boxes, B - A interval):
- A bonus for larger rectangles (+w x area / box area): w 0.2 +0.00 to +1.20 / +0.15 to +1.69, w 0.5
  +0.35 to +2.64 / +1.40 to +4.49.
- w -0.1 (smaller preferred): p95 -0.58 to +0.85 / -0.30 to +1.20. The medians did improve,
  0.788 -> 0.684 and 0.735 -> 0.564, but p95 is the miss.
- Snapping and the outer-edge rectangles on edges up to 4 / 6 px past the box instead of 2: -0.36 to
  +1.06 / -0.56 to +0.26 and -0.26 to +1.44 / -0.55 to +0.41.
- Snapping on the weak (support) edges: -0.73 to +1.06 / -0.86 to +0.38. Snapping and the outer-edge
  rectangles both on the weak edges: 6.60 -> 6.27 (-1.21 to +0.87) / 4.24 -> 4.69 (-0.40 to +1.13).
  This is session 14's "helped the tuning seeds, not the held-out ones", now seen as noise.

Squares, session 17 (the same eight ranges; per-dish pairs over the 743 detector / 737 truth squares):

- Kept: `GraspParams.square_box_side`. Long towel dishes near 45 deg whose one end has no edge (a dark
  dish whose end runs into a dark neighbour or shadow) gave the outer-edge rectangles nothing (one family
  of edges had a single offset), and the rectangle inscribed in the box, which must assume a square near
  45 deg, won 18-23 px off. With both long sides and the one visible end, the fourth side is put where
  the rectangle's far corners meet the box, for rectangles at least 1.25x longer than wide
  (`shapes.SQUARE_BOX_SIDE_ASPECT`). Detector / truth boxes: p95 6.60 -> 6.49 (B - A -0.45 to +0.00) /
  4.24 -> 4.22 (-0.37 to +0.00); over 6 px 42 -> 41 / 23 -> 21; four / six dishes moved by more than
  0.5 px, none worse than 0.3 -> 1.3 px; no slower (1.00x, `--repeat 3`). Without the aspect limit:
  6.60 -> 6.32 (over 6 px 42 -> 39), but square bowls that the inscribed square had fitted moved with
  their truth boxes (0.7 -> 7.4, 1.6 -> 4.2 px; held out 3.84 -> 4.19).
- Tried: up to 3 / 4 offset peaks per side instead of 2 (`_offset_peaks`), where spurious peaks from
  the table at the box edge had pushed a lip's outer edge out: detector 6.60 -> 6.32 / 6.27 (-0.65 to
  +0.00) but truth 4.24 -> 4.30 (+0.00 to +0.27), and more candidates to score. No inscribed rectangle
  at all: 6.60 -> 6.09 over fewer grasps (26 more refused) / truth 4.05 -> 6.19. None near 45 +- 8 deg:
  level (+0.00 to +0.48).
- Test-time augmentation (`Detector(tta=True)`, README) takes the detector squares from 6.33 to 5.71 px
  on the dishes both settings found (-1.49 to +0.34).

Time inside the pipeline (session 11):

- After inference a detection costs more: on the 8 bench frames
  (`edgegrasp bench`, one-thread pipeline) 1.42 ms median per ok grasp,
  against 1.17 ms for the same detections back to back (1.22x): onnxruntime's
  activations evict what the fitters had in the caches.
- Tried and dropped: a frame's detections on 2 threads (a thread pool in
  extract_grasps; OpenCV, the kernels and onnxruntime release the GIL):
  identical grasps but 1.08x slower on the 4.45 dishes of seeds 5000's
  frames and 1.13x on the bench frames: the Python glue and numpy's small
  calls hold the GIL most of the time.

Ellipse pass (session 12; seeds 5000, fastest of 3, interleaved in one process
against the numpy forms):

- The refit band (`kernels.ellipse_band`), the concentric-scale histogram
  (`kernels.ellipse_scale_hist`) and cvcompat.fit_ellipse's axis check
  (`kernels.second_moments`) were numpy chains over a few hundred edge
  points, about 300 us of an ellipse's 1.3 ms: ellipses 1.43 -> 1.19 ms
  (0.835x), all shapes 0.99x (the median sits among polygons and squares).
  Grasps identical on all 2231 whole dishes of seeds 5000 and 3000.
- Where the time goes now, by box size (longest side, seeds 5000, fastest
  of 3): under 50 px 0.78 ms median, 70-85 px 0.95, 85-96 px 1.14, 96-115
  px 1.36, over 115 px (downscaled to `work_px`) 1.37-1.38.
- Tried and dropped: `work_px` 80 (all shapes 0.93x; px 0.527 / 3.80 ->
  0.557 / 4.03, polygon p95 2.83 -> 3.98, irregular 4.38 -> 4.98),
  `work_px_slack` 1.0 (0.998x: the resize costs what the pixels save),
  `depth_stride_px` 800 (polygon and irregular 0.99x). HoughCircles on its 48 px
  map takes ~57 us warm and ~98 us inside extraction; the centroid network's
  onnxruntime call ~145 us of compute (run overhead under 20 us).

Time, session 25 (seed 5000, truth boxes, fastest of 3):

- Where it goes. A circle whose box is under 50 px still takes about 0.54 ms, and 0.6-0.9 ms is
  typical for circles, polygons and ellipses. So most of it is a fixed cost per detection: about
  250 Python calls, and about 40 OpenCV and kernel calls of a few microseconds each. HoughCircles
  takes ~86 us of that, against ~40 us when one map is run again and again. Irregular dishes
  average 2.4 ms: onnxruntime 1.0 (the refiner's first pass, the centroid's extra symmetries and
  the stick strips), the fit 0.76. Squares average 2.4 ms, 1.4 of it the fit, HoughLinesP included.
- Kept: `Crop.sobel` makes one 3-channel Sobel per direction, and `kernels.strongest_channel`
  reads them interleaved. Before, it split the channels and ran six one-plane Sobels. The
  grasps are identical on all 980 extractions (colour and gray). All shapes 0.783 -> 0.738-0.766
  ms in alternating runs.
- Kept: `kernels.centroid_maps` takes the ring's median from a 256-level histogram, not a sort. It
  is the same number, so the grasps are identical. The crop networks' 64 x 64 maps take 54 -> 42 us.
- Kept: distances in vectorised passes of their own, with sqrt instead of hypot: radial_peaks
  42 -> 22 us, circle_refine 42 -> 13 us (its band found once per iteration), ellipse_band
  17 -> 10.5 us, on 1,200 edge points. The two differ in the last bit, which can move a point
  only within 1e-14 px of a bin or band edge. `kernels.circle_scores` builds and scores a circle
  batch in one call (22.7 -> 6.1 us for 4 circles), `kernels.outline_scores` is `Crop.score` in
  one call (10.6 -> 8.0 us), and `kernels.points_in_box` is `edge_points_in_box` (17 -> 1.8 us).
  Grasps are identical on the 980 extractions of seed 5000. The accuracy tables are identical
  on seeds 3000 + 13000 with the detector's boxes.
- Kept: `kernels.near_surface` takes its order statistics from a histogram when the window spans
  under 4096 units. The numbers are the same; a 50 x 50 masked window takes 12.7 -> 3.9 us, where
  it was 9 % of a polygon's time.
- All of these together, timed in one process against the session's starting kernels.py and
  shapes.py (`scripts/ab_grasp_code.py --ref`, alternating detection by detection, fastest of 3):
  all shapes 0.890x and 0.948x (0.861 -> 0.817 ms), circles 0.84-0.87x, ellipses 0.94-0.96x,
  squares 0.95-0.98x, polygons 0.95-0.97x, irregular 0.94-0.95x.
- Kept: `GraspPipeline(opencv_threads=1)`. Frame by frame on 150 scenes of seed 5000, against
  OpenCV's default of 2 threads, the grasp stage took 0.956x and the whole frame 0.979x.
- Inside the pipeline a detection costs 1.3-1.5x: the same detections took 1.29 ms median there,
  0.89 extracted frame by frame alone. That is the caches. Summing a 32 MB array between frames
  costs about what an inference between frames does (1.27 / 1.31 ms against 1.02-1.18 with
  nothing between, one loop).
- Left: whole-process A/B runs a few seconds apart differ by up to 1.3x with identical code. Only
  in-process interleaving (the `--compare` ratios) or microbenchmarks of one step can be compared.
- Tried, not kept:
  - Crop networks on 2 onnxruntime threads: 1.7-1.9x faster alone, but slower inside extraction
    (irregular 2.5 -> 3.2 ms; 2.75 without spinning). Likely cause: the pool's threads sleep
    between the calls, and waking them costs more than the split saves.
  - A frame's detections split between the process and one helper process (the frame in shared
    memory, longest first): grasps identical, grasp stage only 1.15-1.28x faster per frame.
    Each half ran 1.3x slower than in one process, even when the two halves did not overlap.
  - radial_peaks with a squared-distance prefilter: 3 us per circle.
  - The next frame's inference in a thread while this frame's grasps run (one process, results
    identical): 1.06x the frames/s with 2 onnxruntime threads, 0.99x with 1.
  - `irregular_stick_mirrors` 1: pooled detector-box p95 3.51 -> 3.49 px, but fresh ranges 4.09
    -> 4.31 and truth boxes 2.67 -> 2.79, for 2-3 % of the irregular time.

Time, session 26 (seed 5000; grasps identical on its 980 extractions in both kernel forms, and on 600
pipeline frames with the detector's boxes):

- Where the time went, by py-spy with native frames over circles, polygons and ellipses extracted
  back to back: about a quarter in numpy's C code, called from the fitters' glue on a handful of
  candidates (fit_circle's own lines 8 % of all, _contour_fits 10 % of a polygon, _ellipse_scores
  32 us a call, 3.6 calls an ellipse; _rect_scores 50 us a call, two a square; datasets.box_iou 16-20
  us on one pair).
- Kept: one kernel per kind of candidate, building and scoring it (`kernels.circle_candidates`,
  `contour_scores`, `ellipse_scores`, `rect_scores`, `scale_peaks`), the crop's box as Python
  floats (`Crop.box_floats`) for the helpers' arithmetic, the refiner's `from_grid` and a single
  pair's `datasets.box_iou` on floats, only the three longest edge chains converted for the ellipse fits. numpy's cos, sin,
  hypot and arctan2 stay where they were: Python's math.hypot differs from numpy's (and numba's) in
  the last bit on 0.6 % of random pairs, which would move a tie.
- In one process, the final code against the session's start (`scripts/ab_grasp_code.py --repeat 5`,
  two runs): all shapes 0.936x and 0.920x, circles 0.851x, ellipses 0.944x and 0.900x, polygons
  0.975x and 0.953x, squares 0.940x and 0.987x, irregular 0.976x and 1.026x.
  Inside the pipeline (`--pipeline`): the median detection 0.910x and 0.915x (1.232 -> 1.121 ms and
  1.170 -> 1.071 ms), frames 0.968x and 0.980x.
- Tried, not kept:
  - The refiner's half turn (the first of the centroid's symmetries) in the first pass's batch, since
    three quarters of the irregular dishes ask for the centroid after the fit: batched answers are
    bit-identical, but in the pipeline irregular dishes took 3.120 -> 3.111 ms (the batch of 2 costs
    1.55x a run of 1, and the later single run was no colder than that).
  - `area_resize` with the horizontal pass over whole transposed rows, or over the output pixels
    tap by tap (gathers): bit-identical, no faster (60-100 us on a 150 px colour crop either way).
  - onnxruntime session options for the crop networks (no memory pattern, no arena, basic
    optimisation) and the models simplified with fixed batch 1 (onnxsim): within noise. A crop
    network's run costs 2-2.5x its warm time inside extraction because its weights and code come
    back from memory: after a 32 MB sweep 637 us, after 8 MB 207 us, warm 246 us.
  - Transparent huge pages for the heap (GLIBC_TUNABLES=glibc.malloc.hugetlb=1): no change.
- Measured: a frame's first detection pays most of the pipeline's penalty (circles 1.24 ms first
  in a frame against 0.78 later; alone, 0.79 and 0.66). Extraction pinned to one core while the
  detector ran in a loop on the other took 1.06-1.14 ms per detection, against 1.04-1.07 with the
  other core idle and 1.19-1.24 with inference between frames on the same core: splitting the
  stages over the two cores would buy about 10 % per detection, at a one-thread inference's latency.

Time, session 27 (seed 5000; maps, fits and grasps identical: the 980 extractions in both kernel
forms, 600 pipeline frames with the detector's boxes):

- Where it went inside the pipeline (per-function self time over 200 fresh frames, polygons and
  ellipses): the two Canny maps 84 us, cv2.findContours 30 us a call (2.3 a dish), the direct
  ellipse fit 26 us a call (4.7 an ellipse dish), the area resize of big crops 108 us, the blur
  61 us, the 3-channel Sobel 44 us, the colour mask 45 us.
- Kept: `kernels.canny_pair`. It computes both Canny maps from one pass of magnitudes and
  non-maximum suppression (OpenCV's fixed-point sectors and tie rules). It also returns the first
  map's points (cv2.findNonZero's order) and the second map's 3 x 3 dilation (`_support_near` at
  the default `support_px`). The maps equal cv2.Canny's on the 1,568 work crops of seed 5000 and
  on 3,000 random ones. Past the threshold test its suppression is arithmetic, not branches:
  51 against 55 us, where branch-free over every pixel took 67-128 us.
- Kept: `kernels.nonzero_points` for the other cv2.findNonZero calls: 18.8 -> 10.6 us on the weak
  maps.
- Kept: `kernels.ellipse_direct`, cv2.fitEllipseDirect's arithmetic with the 3 x 3 eigenproblem
  solved from its cubic. It gives the same float32 box on all 823 fits of the extractions and on
  2,998 of 3,000 random sets (two differ in the last digit), at 13.9 -> 5.4 us a fit. Degenerate
  sets go to OpenCV: nearly collinear points, and sets where OpenCV would shift the points at
  random or divide by zero.
- Kept: unsigned indices where a kernel computes its index (numba wraps signed ones around):
  canny_pair 79 -> 68 us, colour_mask 33 -> 31 us, area_resize 60 -> 52 us.
- Kept: `kernels.otsu_mask`, the Otsu mask's threshold, polarity and cut to the box in two passes,
  where Crop.otsu made six to seven OpenCV calls. Same masks on 2,352 cases of seed 5000's crops;
  6.3 -> 4.0 us warm; inside the pipeline against the commit before, the median detection took
  0.985x and frames 0.995x.
- All of these together against the session's start (`scripts/ab_grasp_code.py --repeat 5`): all
  shapes 0.882x, circles 0.885x, ellipses 0.837x, polygons 0.957x, squares 0.914x, irregular
  0.961x. Inside the pipeline (`--pipeline`): the median detection 1.133 -> 1.012 ms (0.893x),
  frames 0.976x.
- Measured, not a cost to remove: the pipeline's penalty is the new frame, not the detector's use
  of the core.
  - The same frame four times over, with an inference before each: median detection 0.88 ms,
    against 1.07-1.15 for each frame once. Repeated data finds the caches and the branch
    predictors trained.
  - The detector in its own process (one thread, pinned to the other core), grasps in this one:
    98-100 frames/s against 62-65 for one pipeline, but the median detection was 1.08-1.10
    against 1.06-1.15.
  - Detector session options (no arena, no memory pattern, neither): extraction after inference
    0.871-0.888 ms, all within noise.
  - Garbage collection: 4 ms over 300 frames.
- Tried, not kept:
  - Reading the frame and depth once after inference: median detection 1.068 -> 1.038 ms, but
    the grasp stage with the read cost the same (7.54 / 7.52 ms a frame).
  - All of a frame's front ends before any fit: 7.79 / 7.81 ms a frame.
  - A frame's detections grouped by shape: median 1.066 -> 1.041 and 1.172 -> 1.129 ms, frames
    7.73 / 7.69 and 8.53 / 8.56 ms. It only moves the frame's first-detection penalty onto the
    circles, so the median looks better with no time saved.
  - A load per cache line of a big crop before its area resize: 1.020x.
  - A numba Sobel fused with the strongest channel: bit-identical, 79 against 28 us.
  - Otsu's histogram straight from the colour crop, skipping the gray image for circles and
    ellipses. OpenCV's BGR2GRAY is (3735 B + 19235 G + 9798 R + 2^14) >> 15 on all 2^24
    colours, so the numbers were the same, but it was no faster: circles 0.973x, ellipses 1.011x;
    in the pipeline the median detection took 1.010x.

Time, session 28 (seed 5000's 300 frames through `GraspPipeline`, detector boxes at conf 0.25;
grasps identical wherever code changed: the 980 extractions, 900 pipeline frames):

- Kept: the box refiners' first passes over a frame's boxes in one run per refiner
  (`_RefinerBatch`, `BoxRefiner.answers_many`); onnxruntime gives a crop the same numbers in a
  batch as alone. A run has a cost of its own that inside the pipeline is most of it: a refiner's
  run of one crop took 550-590 us there (220-290 warm), of two 990-1,010, of three 1,280-1,360, of
  four 1,470-1,520. A/B in one process over 900 frames: squares 1.869 -> 1.718 ms median,
  irregular 2.747 -> 2.657, the grasp stage 0.988x, frames 1.000x.
- Kept: `runtime.StagedPipeline` (detection on one thread in a worker process, grasps here, the
  stages of successive frames at once): 83-107 frames/s against 60-78 for one pipeline in the same
  runs (eight passes), the median detection a little slower (0.85-1.12 ms against 0.77-1.06).
- Tried, not kept: the refiners' batch on a helper thread while the frame's other detections are
  fitted first (in the grasp stage the detector's second core is idle). The grasp stage took
  0.948-0.975x, but everything on the main thread slowed (circles 0.59 -> 0.72 and 0.65 -> 0.72
  ms), with the batch's numpy glue in the thread (the GIL) and with only the onnxruntime run there
  alike: the two cores slow each other down.
- Tried, not kept: the grasp stage split over two processes (the other one holding the frames too,
  detections shared by expected cost): grasp stage 0.79x, frames 0.908x (70.0 -> 77.1 frames/s),
  less than the staged pipeline gives, for a second copy of the grasp side.
- Measured: what ran just before sets a small call's cost. The same cv2.fillPoly of a 135-point
  outline and the same 5 x 5 blur of a 100 x 100 colour crop (the same data every time) took
  32 / 52 us right after inference, 14 / 28 us after the frame's grasps and 6.5 / 17 us run again
  at once. Data eviction alone costs less: an extraction after an 8 MB or 32 MB sweep of memory
  took 1-14 % longer than warm (two runs), reading the dish's pixels back after the sweep changed
  nothing, and a cold 110 x 110 x 3 copy out of a frame took 5.5 us against 2.0. A dish's first
  extraction ever took 1.10x its second.
- Measured: onnxruntime's `session.intra_op.allow_spinning` 0 for the detector (it already stops
  spinning after each run): extraction 1.116 / 1.119 ms, inference 6.96 -> 8.00 ms.
- Kept: `circle_hough_px` 48 -> 40 (GraspParams has the errors on five seed ranges): circles
  0.90-0.94x in the grasp bench, 0.949x and 0.966x inside the pipeline.
- Tried, not kept: cv2.fillPoly and cv2.erode of an outline's depth mask as one numba loop. It
  gave OpenCV's masks wherever the rounded vertices lie inside the mask (70 % of seed 5000's
  outlines; OpenCV clips the others' outlines its own way, so they went to OpenCV), and the grasps
  were identical, but inside the pipeline the outline's depth took 116 us a call against 108:
  a compiled loop that runs once per detection finds its code and data as cold as OpenCV's.
- Tried, not kept: the staged pipeline's worker and this process's thread pinned to a core each
  (sched_setaffinity): the median detection 0.95x-0.82x in one run of three pairs, within 3 % either
  way in the next run of four. Pinning only the worker, or one pipeline's main thread, did nothing.
- Tried, not pursued: the square refiner quantized to INT8 (onnxruntime QDQ, U8 activations and S8
  per-channel weights, convolutions only): 237 against 218 us warm for one crop, 417 against 549
  for three. A frame has one or two crops per refiner, and the quantization would have had to
  keep the 6 px p95 of irregular dishes.
- Tried, not kept (`scripts/bench_grasp.py --compare`, seed 5000, fastest of 3): `early_accept_score`
  0.8 (all 0.995x; square p95 4.66 -> 5.52, polygon median 0.65 -> 0.77 px) and 0.85; `blur_ksize` 5
  (1.01x, medians worse); `ellipse_max_chains` 2 (ellipses 0.977x); `ellipse_mask_outlines` none
  (ellipses 0.92-0.95x, but p95 5.77 -> 8.76 px on seed 3000 and 2.37 -> 5.51 on 11000);
  `crop_margin_frac` 0.10 (0.962x, polygon median 0.65 -> 0.69, ellipse p95 1.90 -> 2.01).
- The session's grasp changes against its start, inside the pipeline (the start emulated in the
  same process: no batch, `circle_hough_px` 48; 900 frames each, two runs): the median detection
  1.044 -> 1.038 and 1.013 -> 0.998 ms (0.994x, 0.986x), the grasp stage 0.982x and 0.986x,
  frames 0.992x and 0.997x.
- The machine's spells: the grasp bench (`--repeat 3`, all shapes, fastest of 3) gave 0.50-0.66 ms
  at 12:44-12:46 UTC (three runs) and 0.77-0.85 ms between 12:59 and 13:09 (the first on the code
  before the `circle_hough_px` change only); frames/s of one pipeline on seed 5000 ranged 59-82
  over the session.
- Where the median sits (detector boxes, 1,349 detections, a run whose median was 0.967 ms): at
  least a tenth of each shape's detections are refused at once (cut off; 0.01-0.03 ms), a quarter
  of the squares; then circles p25 / p50 / p75 0.37 / 0.61 / 0.89 ms, ellipses 0.58 / 0.81 / 1.08,
  polygons 0.61 / 0.83 / 1.23, squares 1.72 median, irregular 2.75. The median is a big circle's
  or a middling ellipse's or polygon's time. By the box's long side (a slower run, median 1.048):
  circles 0.56 ms at 40-60 px and 0.84-0.97 above 60, ellipses 0.97-1.17 above 80, polygons
  0.90-1.12 above 60; level above the work size (crops over 115 px are downscaled to 96).

Time, session 29 (seed 5000's 300 frames, detector boxes at conf 0.25; prototypes outside the
package unless said; the machine ran slow for most of the session: one pipeline 52-70 frames/s):

- What the pipeline costs the grasp code. The same frames' grasps on detections made beforehand
  (`GraspPipeline.finish`, no inference between frames), frame by frame in turn with one pipeline,
  four passes: median detection 0.82-1.01 ms alone against 0.88-1.14 in the pipeline (1.07-1.27x).
  In three passes taking turns: alone 0.78-0.84 ms, the staged pipeline 1.04-1.10, one pipeline
  1.02-1.06.
  `scripts/bench_pipeline.py` now has the stage alone as a third kind ("grasps only"). Its runs at
  14:34 / 14:58 UTC: alone 0.76-0.80 / 0.85-0.90 ms, one pipeline 0.98-1.06 / 0.97-1.03, staged
  0.92-1.08 / 1.00-1.04. Over the session's 40 passes of grasps alone (these scripts and the
  prototypes), the median detection was 0.61-0.98 ms.
- Why the staged pipeline's caller pays it too, though its core runs no inference:
  - Grasps alone pinned to one core, with an inference loop pinned to the other: no slower
    (0.64-0.82 against 0.70-0.85 ms in the same runs).
  - In turns frame by frame, eight passes, means of the pass medians (grasps alone, one core):
    nothing before a frame 0.920 ms; a 3 ms sleep 1.044; a 520 KB copy and a pickle round trip of a
    frame's result 0.952; the result sent through a pipe to a process that answers after 3 ms
    1.078.
  - The staged caller waits 0.9-3.3 ms for the worker before most frames (median; the worker's
    one-thread inference is the slower stage), and a core that sleeps finds its caches cold.
  - Tried, not kept: the caller polling the worker's pipe for up to 20 ms instead of sleeping in
    `multiprocessing.connection.wait`. Frame by frame in turn, pinned, eight passes: 0.983x. It
    also burns the core while it waits.
  - The staged caller's excess taken apart with a worker whose detector answers from a cache after
    a first pass (the grasps the same), both pinned, four passes in turns with grasps alone each;
    staged / alone, the four passes' ratios:
    - answering at once (no inference, no wait): 0.98-1.14;
    - after a 9 ms sleep (the caller waits, no inference): 1.13-1.19;
    - after a 9 ms busy wait: 1.09-1.19;
    - after a real inference whose answer it drops: 1.07-1.45.
    - So the hand-over, the wait and the inference on the other core each cost a few per cent;
      none alone is the excess.
  - The staged worker on two onnxruntime threads (`StagedPipeline(detector_threads=2)`), four
    passes in turns with the default one: 70-83 against 89-106 frames/s, and the median detection
    0.97-1.14 against 0.87-1.03 ms. Its second thread runs on the caller's core, so the default
    stays 1.
- Tried, not kept: transparent huge pages for the malloc heap (`GLIBC_TUNABLES=glibc.malloc.hugetlb=1`;
  THP is "madvise" here, and the process then held ~550 MB of huge pages). A first three pairs of
  runs looked 0.85-0.9x. Then five pairs of `bench_pipeline.py --passes 2`, taking turns which went
  first: one pipeline's median detection 0.944 ms without and 0.946 with; staged 0.960 and 0.945;
  grasps alone 0.808 and 0.745; the pairs' differences ran both ways.
- Measured, not taken (they trade accuracy for time; `scripts/bench_grasp.py --compare`):
  - A smaller work size per shape, inside the pipeline (one pass each, both in turns): circles at
    64 px 0.972x the median detection; circles and polygons at 72, 0.941x; circles 64, polygons 80,
    ellipses 88, 0.944x; circles 64, ellipses 80, polygons 72 with `early_accept_score` 0.7,
    0.900x (two passes).
  - Their cost with the detector's boxes, held out (seeds 3000 / 9000):
    - circles at 64: median 0.48 -> 0.62 and 0.45 -> 0.68 px, p95 level;
    - ellipses at 72: p95 7.29 -> 7.53 and 5.64 -> 9.46;
    - polygons at 72 with early acceptance at 0.7: median 0.64 -> 0.99 and 0.59 -> 0.90, p95
      3.90 -> 5.01 and 3.23 -> 4.06.
  - Early acceptance at 0.7 for polygons alone: their p95 level or within 0.33 px on five ranges,
    truth and detector boxes, for 0.05-0.16 px more median.
    - On seed 5000, the closed Canny outline won for 39 of 98 polygons, the colour outline for 33
      and the paper's Otsu outline for 26.
    - The paper's outline scored 0.62 median: each candidate is needed.
- Where extraction's time goes (py-spy, native frames, 97 Hz, two pipeline passes, samples inside
  `_extract`): OpenCV 24 %, onnxruntime 14 % (the crop networks), numpy's C code 13 % (mostly the
  making of small arrays and ufunc dispatch), compiled kernels ~12 % (no symbols), Python lines 19
  %, malloc / free and the rest of libc and libm 10 %.
  - A circle makes ~100 Python calls and ~100 calls of builtins; an ellipse 185 and 233; a polygon
    124 and 165.
  - `kernels.colour_mask` takes 18 us warm on a 100 x 100 crop and 45-80 inside the pipeline.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Callable, Sequence

import cv2
import numpy as np

from edgegrasp.datasets.dataset import box_iou
from edgegrasp.grasp import box_refiner, centroid_net, kernels, stick_net
from edgegrasp.grasp import shapes as _shapes
from edgegrasp.grasp.camera import CameraIntrinsics, as_transform, camera_to_robot
from edgegrasp.grasp.depth import depth_at, top_surface_depth
from edgegrasp.grasp.params import GraspParams
from edgegrasp.results import Detections, Grasp, ShapeType

CUT_OFF_REASON = "cut off by the image border"
_DEFAULT_PARAMS = GraspParams()  # frozen: one shared instance
_SQUARE3 = np.ones((3, 3), np.uint8)


@dataclass
class GraspGeometry:
    """What the pick planner needs beyond a `Grasp`, in image pixels.

    center_uv: the dish centre. extent_closing / extent_across: the dish's
    extent along the closing axis (yaw) and across it. rim: the gripper
    grips the rim at the grasp point (circle, square, ellipse) rather than
    straddling the whole dish (polygon, irregular).
    """

    center_uv: tuple[float, float]
    extent_closing: float
    extent_across: float
    rim: bool


def _to_u8(crop: np.ndarray) -> np.ndarray:
    """Any supported crop (gray, BGR/RGB, BGRA, 8/16-bit or float) -> uint8, HxW or HxWx3 whose pixels are
    contiguous (rows may keep the image's stride: OpenCV takes such views without a copy)."""
    if crop.ndim == 3:
        if crop.shape[2] == 1:
            crop = crop[:, :, 0]
        elif crop.shape[2] in (3, 4):
            crop = crop[:, :, :3]
        else:
            raise ValueError(f"image has {crop.shape[2]} channels")
    if crop.dtype == np.uint8:
        pix = crop.strides[-1] == 1 and (crop.ndim == 2 or crop.strides[-2] == crop.shape[-1])
        return crop if pix else np.ascontiguousarray(crop)
    f = crop.astype(np.float32)
    f[~np.isfinite(f)] = 0
    lo, hi = float(f.min()), float(f.max())
    if hi - lo < 1e-12:
        return np.zeros(f.shape, np.uint8)
    return np.clip((f - lo) * (255.0 / (hi - lo)) + 0.5, 0, 255).astype(np.uint8)


def _to_crop_px(q, sx: float, sy: float) -> np.ndarray:
    """A work-crop point (x, y) in crop pixels (pixel centres map onto pixel centres); on Python floats,
    the same numbers as the array arithmetic applied to the outline."""
    x, y = np.asarray(q, np.float64).tolist()
    return np.array([(x + 0.5) / sx - 0.5, (y + 0.5) / sy - 0.5])


def _join(*notes: str | None) -> str | None:
    out = [n for n in notes if n]
    return "; ".join(out) if out else None


def extract_grasp_geometry(
    image: np.ndarray,
    box_xyxy: Sequence[float],
    shape: "ShapeType | str",
    depth: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
    cam_to_robot: np.ndarray | None = None,
    params: GraspParams | None = None,
    class_name: str | None = None,
) -> tuple[Grasp, GraspGeometry | None]:
    """As `extract_grasp`, also returning the fitted dish geometry (None when the grasp failed)."""
    return _extract(image, box_xyxy, shape, depth, camera, cam_to_robot, params, class_name, None)


def _extract(image, box_xyxy, shape, depth, camera, cam_to_robot, params, class_name,
             first_pass: "_RefinerPass | None") -> tuple[Grasp, GraspGeometry | None]:
    """`extract_grasp_geometry`, with the box refiner's first pass over this box when the frame's
    batch already ran it (`_RefinerBatch`)."""
    shape = ShapeType.parse(shape)
    p = params or _DEFAULT_PARAMS
    if camera is not None and not isinstance(camera, CameraIntrinsics):
        raise TypeError(f"camera: expected CameraIntrinsics or None, got {type(camera).__name__}"
                        + (" (CameraIntrinsics.from_dict makes one)" if isinstance(camera, dict) else ""))
    try:
        img = np.asarray(image)
        if img.ndim not in (2, 3) or img.shape[0] == 0 or img.shape[1] == 0:
            return Grasp.failed(shape, f"invalid image of shape {img.shape}"), None
        H, W = img.shape[:2]
        box = np.asarray(box_xyxy, dtype=np.float64).reshape(-1)
        problem = _box_problem(box, H, W, p)
        if problem:
            return Grasp.failed(shape, problem), None
        x1, y1, x2, y2 = box.tolist()
        m = p.border_margin_px
        bx1, by1, bx2, by2 = max(x1, 0.0), max(y1, 0.0), min(x2, W - 1.0), min(y2, H - 1.0)
        refiner = box_refiner.setting(p, shape.value)
        refined_point = None
        if refiner:
            (x1, y1, x2, y2), refined_point = _refined_box(img, box, refiner, shape.value, p, class_name, first_pass)
            if p.reject_cut_off and touches_border((x1, y1, x2, y2), (H, W), m):
                return Grasp.failed(shape, CUT_OFF_REASON), None
            bx1, by1, bx2, by2 = max(x1, 0.0), max(y1, 0.0), min(x2, W - 1.0), min(y2, H - 1.0)
            if min(bx2 - bx1, by2 - by1) < p.min_box_px:
                return Grasp.failed(shape, "box too small (after the box refiner)"), None
        crop, (cx0, cy0), (sx, sy) = _work_crop(img, (bx1, by1, bx2, by2), camera, p)
        if refined_point is not None and shape is ShapeType.IRREGULAR:
            crop.caller_point_below = p.irregular_refiner_point_below
        fit = _shapes.FITTERS[shape.value](crop)
        if sx != 1.0 or sy != 1.0:
            inv = 1.0 / math.sqrt(sx * sy)
            fit.point, fit.center = _to_crop_px(fit.point, sx, sy), _to_crop_px(fit.center, sx, sy)
            if fit.outline is not None:
                fit.outline = (np.asarray(fit.outline, np.float64) + 0.5) / np.array([sx, sy]) - 0.5
            fit.extent_closing *= inv
            fit.extent_across *= inv
    except _shapes.NoGrasp as e:
        return Grasp.failed(shape, str(e)), None
    except (cv2.error, ValueError, FloatingPointError, np.linalg.LinAlgError, ZeroDivisionError) as e:
        return Grasp.failed(shape, f"grasp extraction error: {type(e).__name__}: {str(e).strip()[:120]}"), None

    u, v = float(fit.point[0]) + cx0, float(fit.point[1]) + cy0
    quality = min(max(float(fit.score), 0.0), 1.0) if not math.isnan(fit.score) else None
    if refined_point is not None and shape is ShapeType.IRREGULAR and (quality or 0.0) < p.irregular_refiner_point_below:
        u, v = (float(t) for t in refined_point())
        fit.center = np.array([u - cx0, v - cy0])  # an irregular dish's point is its centroid
        fit.note = "box refiner's centroid" + (f" (yaw from the {fit.note})" if fit.note else "")
    if shape is ShapeType.IRREGULAR and class_name in p.irregular_stick_classes and p.irregular_stick_model \
            and p.use_fallbacks and img.ndim == 3 and img.shape[2] in (3, 4) and math.isfinite(u + v + fit.yaw_deg) \
            and fit.extent_closing <= p.irregular_stick_max_aspect * fit.extent_across:
        try:  # the model was trained on the point and box that reach here, in colour frames
            u, v = (float(t) for t in stick_net.load(p.irregular_stick_model).point(
                img, np.array([u, v]), fit.yaw_deg, np.array([x1, y1, x2, y2]), p.irregular_stick_mirrors, _to_u8))
            fit.center = np.array([u - cx0, v - cy0])
            fit.note = "stick network" + (f" (yaw from the {fit.note})" if fit.note else "")
        except (ValueError, cv2.error, FloatingPointError):  # e.g. a box too short along the sticks: the point stays
            pass
    if p.reject_cut_off and p.square_cut_overshoot_px > 0 and shape is ShapeType.SQUARE:
        if _overshoot(fit, cx0, cy0, W, H) > p.square_cut_overshoot_px:
            return Grasp.failed(shape, CUT_OFF_REASON), None
    if not (math.isfinite(u) and math.isfinite(v) and math.isfinite(fit.yaw_deg)) or not (-1 <= u <= W and -1 <= v <= H):
        return Grasp.failed(shape, "grasp point outside the image"), None
    if p.min_quality > 0 and (quality or 0.0) < p.min_quality:
        reason = f"doubtful fit: quality {quality or 0.0:.2f} < min_quality {p.min_quality:g}"
        return Grasp(shape=shape, ok=False, reason=reason, quality=quality), None
    center = (float(fit.center[0]) + cx0, float(fit.center[1]) + cy0)
    geom = GraspGeometry(center, float(fit.extent_closing), float(fit.extent_across), fit.rim)

    outline = None if fit.outline is None else fit.outline + (cx0, cy0)
    depth_m, cam_xyz, rob_xyz, depth_note = _depth_and_frames(
        depth, u, v, center, fit.rim, outline, camera, cam_to_robot, p
    )
    g = Grasp(
        shape=shape, ok=True, u=u, v=v, yaw_deg=float(fit.yaw_deg), depth_m=depth_m,
        camera_xyz=cam_xyz, robot_xyz=rob_xyz, reason=_join(fit.note if p.note_method else None, depth_note),
        quality=quality,
    )  # fmt: skip
    return g, geom


def _box_problem(box: np.ndarray, H: int, W: int, p: GraspParams) -> str | None:
    """Why a detection's box (float64, the caller's convention) gets no grasp before any fitting, or
    None."""
    if box.size != 4:
        return "invalid box (not four finite numbers)"
    x1, y1, x2, y2 = box.tolist()
    if not (math.isfinite(x1) and math.isfinite(y1) and math.isfinite(x2) and math.isfinite(y2)):
        return "invalid box (not four finite numbers)"
    if x2 <= x1 or y2 <= y1:
        return "degenerate box"
    if x2 <= 0 or y2 <= 0 or x1 >= W - 1 or y1 >= H - 1:
        return "box outside the image"
    if p.reject_cut_off and touches_border((x1, y1, x2, y2), (H, W), p.border_margin_px):
        return CUT_OFF_REASON
    if min(min(x2, W - 1.0) - max(x1, 0.0), min(y2, H - 1.0) - max(y1, 0.0)) < p.min_box_px:
        return "box too small"
    return None


def touches_border(box: Sequence[float], hw: tuple[int, int], margin: float) -> bool:
    """Whether a box (the caller's convention) comes within `margin` px of the image's outermost pixel
    centres: the cut-off test (`GraspParams.border_margin_px`)."""
    H, W = hw
    return bool(box[0] <= margin or box[1] <= margin or box[2] >= W - 1 - margin or box[3] >= H - 1 - margin)


@dataclass
class _RefinerPass:
    """One run of a box refiner over a box: its box (pixel edges) and centroid (pixel centres), the
    input region, the input maps and the answers (one row per symmetry element)."""

    box: np.ndarray
    centroid: np.ndarray
    region: tuple[int, int, int, int]
    maps: np.ndarray
    answers: np.ndarray


def _refiner_input(img: np.ndarray, b: np.ndarray) -> tuple[tuple[int, int, int, int], np.ndarray]:
    """The input region and maps of a box refiner for a pixel-edge box `b` in the image."""
    reg = box_refiner.input_region(b, img.shape[:2])
    return reg, box_refiner.network_input(_to_u8(img[reg[1]:reg[3], reg[0]:reg[2]]), reg)


def _refiner_pass(reg, maps, answers: np.ndarray) -> _RefinerPass:
    return _RefinerPass(*box_refiner.to_image(answers.mean(0), reg), reg, maps, answers)


def _refiner_symmetries(shape: str, p: GraspParams) -> "tuple[int, ...]":
    return box_refiner.symmetry_elements(p.irregular_refiner_symmetries if shape == "irregular" else 1)


class _RefinerBatch:
    """A frame's box refiner first passes, one network run per refiner over all its boxes (the inputs
    made, the runs and their answers turned into `_RefinerPass`es), when the first detection asks.
    Why: each run has a cost of its own, which inside the pipeline is most of it (a refiner's run of
    one crop ~550-590 us there, of two ~990, against ~220-290 us warm), and a batch pays it once per
    frame. Keeps the time it took (ms) and which detection asked first."""

    def __init__(self, img, boxes, kinds, names, p: GraspParams, refined: "set[int]") -> None:
        self.refined = refined  # the detections whose shape type has a refiner
        self._frame = (img, boxes, kinds, names, p, refined)  # what `_refiner_first_passes` takes
        self.ran: "dict[int, _RefinerPass]" = {}
        self.asked_by: int | None = None
        self.spent_ms = 0.0

    def get(self, i: int) -> "_RefinerPass | None":
        """Detection i's first pass; None where the batch left its box out (its extraction then runs
        the pass itself) or where it has no refiner."""
        if self.asked_by is None and i in self.refined:
            self.asked_by = i
            t0 = time.perf_counter()
            try:
                self.ran = _refiner_first_passes(*self._frame)
            finally:
                self.spent_ms = (time.perf_counter() - t0) * 1e3
        return self.ran.get(i)


def _with_refiner(shapes: "list[ShapeType]", p: GraspParams) -> "set[int]":
    """The indices of the detections whose shape type has a box refiner under `p`."""
    return {i for i, k in enumerate(shapes) if box_refiner.setting(p, k.value)}


def _refiner_first_passes(img: np.ndarray, boxes: np.ndarray, shapes: "list[ShapeType]",
                          class_names: "list[str | None]", p: GraspParams,
                          refined: "set[int] | None" = None) -> "dict[int, _RefinerPass]":
    """The box refiners' first passes over a frame's boxes (the caller's convention) of the detections
    in `refined` (default `_with_refiner`: those whose shape type has a refiner), by detection index,
    one network run per refiner. Boxes refused before the refiner are left out, and so is a
    box whose input fails here, or a batch whose run fails (non-finite answers): their extractions
    run the pass themselves and meet the error there, as alone."""
    half = 0.0 if p.box_pixel_edges else 0.5
    H, W = img.shape[:2]
    groups: dict[str, list] = {}
    for i in sorted(_with_refiner(shapes, p) if refined is None else refined):
        box, shape, name = np.asarray(boxes[i], np.float64).reshape(-1), shapes[i], class_names[i]
        if _box_problem(box, H, W, p):
            continue
        try:
            reg, maps = _refiner_input(img, box + half)
        except (ValueError, OverflowError, cv2.error):
            continue
        groups.setdefault(shape.value, []).append((i, reg, maps, name if p.box_refiner_class else None))
    out: dict[int, _RefinerPass] = {}
    for shape, items in groups.items():
        net = box_refiner.load(box_refiner.setting(p, shape), shape)
        elements = _refiner_symmetries(shape, p)
        try:
            got = net.answers_many([(maps, name, elements) for _, _, maps, name in items])
        except ValueError:
            continue
        for (i, reg, maps, _), answers in zip(items, got):
            out[i] = _refiner_pass(reg, maps, answers)
    return out


def _refined_box(img: np.ndarray, box: np.ndarray, model: str, shape: str, p: GraspParams,
                 class_name: str | None, first_pass: "_RefinerPass | None" = None,
                 ) -> "tuple[list[float], Callable[[], np.ndarray] | None]":
    """The box refiner's box in the caller's convention (the refiner works on pixel edges), and a
    function that gives its centroid (pixel centres) averaged over `irregular_refiner_point_symmetries`
    (run only when the centroid becomes the grasp point); the given box and None when the refined one
    is too far from it (`box_refiner_min_iou`), or when the given box is near the image border and the
    refined one does not reach it (`box_refiner_border_px`). An irregular box that the first pass moved
    far is refined again from the answer (`irregular_second_pass_cells`). `first_pass`: the first pass
    over this box, already run (the frame's `_RefinerBatch`)."""
    half = 0.0 if p.box_pixel_edges else 0.5
    given = box + half
    H, W = img.shape[:2]
    name = class_name if p.box_refiner_class else None
    net = box_refiner.load(model, shape)
    elements = _refiner_symmetries(shape, p)

    def run(b: np.ndarray) -> _RefinerPass:
        reg, maps = _refiner_input(img, b)
        return _refiner_pass(reg, maps, net.answers(maps, name, elements))

    first = first_pass if first_pass is not None else run(given)
    b, reg = first.box, first.region
    cells = p.irregular_second_pass_cells
    if shape == "irregular" and cells >= 0:
        cell = np.array([reg[2] - reg[0], reg[3] - reg[1]] * 2) / box_refiner.GRID_CELLS
        if (np.abs(b - given) / cell).max() > cells:
            # A box that far off may have left part of the dish outside the first input region (a
            # chopstick pair's box that snapped to the bowl under it); the region around the answer holds it.
            second = run(b)
            if box_iou(second.box, given)[0, 0] >= p.box_refiner_min_iou:  # else the first answer stands
                first = second
    b, reg, maps, answers = first.box, first.region, first.maps, first.answers
    if box_iou(b, given)[0, 0] < p.box_refiner_min_iou:
        return box.tolist(), None
    if min(given[0], given[1], W - given[2], H - given[3]) <= p.box_refiner_border_px:
        # The refiners never saw a dish cut by the border: on such a crop they answer a smaller, whole
        # dish, which would pass the border check (and the square overshoot check). Near the border the
        # refined box only decides whether the dish is cut off (it reaches the border); else the given box.
        if not touches_border(b - half, (H, W), p.border_margin_px):
            return box.tolist(), None

    def point() -> np.ndarray:
        # The mean over more symmetries errs less, and costs a network run per symmetry: only for the
        # dishes whose grasp point it becomes, and past the half turn only where the first two disagree.
        # The answers of the pass itself are reused.
        got = dict(zip(elements, answers))

        def mean_of(group: "tuple[int, ...]") -> np.ndarray:
            rest = tuple(g for g in group if g not in got)
            if rest:
                got.update(zip(rest, net.answers(maps, name, rest)))
            return np.mean([got[g] for g in group], 0)

        want = box_refiner.symmetry_elements(p.irregular_refiner_point_symmetries)
        if len(want) > 2 and p.irregular_refiner_point_agree_px > 0:
            two = box_refiner.SYMMETRIES[2]
            c = mean_of(two)
            c0, c1 = (box_refiner.to_image(got[g], reg)[1] for g in two)
            if math.hypot(*(c0 - c1)) <= p.irregular_refiner_point_agree_px:
                return box_refiner.to_image(c, reg)[1]
        return box_refiner.to_image(mean_of(want), reg)[1]

    return (b - half).tolist(), point


def _overshoot(fit: "_shapes.ShapeFit", cx0: float, cy0: float, W: int, H: int) -> float:
    """How far (px) the fitted rectangle (centre, closing axis yaw, extents) reaches beyond the image's
    pixel centres 0 .. W - 1, 0 .. H - 1 (negative: how far inside it stays)."""
    t = math.radians(fit.yaw_deg)
    c, s = abs(math.cos(t)), abs(math.sin(t))
    hx = 0.5 * (fit.extent_closing * c + fit.extent_across * s)
    hy = 0.5 * (fit.extent_closing * s + fit.extent_across * c)
    x, y = float(fit.center[0]) + cx0, float(fit.center[1]) + cy0
    return max(hx - x, hy - y, x + hx - (W - 1), y + hy - (H - 1))


def _work_crop(img: np.ndarray, box, camera: CameraIntrinsics | None, p: GraspParams):
    """The `Crop` that the shape fitters see for a pixel-edge box inside the image: the box plus a
    margin, as uint8, downscaled to `work_px`; also the crop's origin (cx0, cy0) in the image and
    the scale (sx, sy) from crop to work pixels."""
    H, W = img.shape[:2]
    bx1, by1, bx2, by2 = box
    margin = max(p.crop_margin_min_px, p.crop_margin_frac * min(bx2 - bx1, by2 - by1))
    cx0, cy0 = max(0, math.floor(bx1 - margin)), max(0, math.floor(by1 - margin))
    cx1, cy1 = min(W, math.ceil(bx2 + margin) + 1), min(H, math.ceil(by2 + margin) + 1)
    col = _to_u8(img[cy0:cy1, cx0:cx1])
    half = 0.5 if p.box_pixel_edges else 0.0
    crop_box = [bx1 - cx0 - half, by1 - cy0 - half, bx2 - cx0 - half, by2 - cy0 - half]
    if camera is not None:
        ppx, ppy = camera.cx - cx0, camera.cy - cy0
    else:
        ppx, ppy = (W - 1) / 2.0 - cx0, (H - 1) / 2.0 - cy0
    # Work at reduced resolution on big boxes (speed); coordinates map by pixel centres.
    sx = sy = 1.0
    big = max(bx2 - bx1, by2 - by1)
    if p.work_px > 0 and big > p.work_px * max(1.0, p.work_px_slack):
        h0, w0 = col.shape[:2]
        nw, nh = max(1, round(w0 * p.work_px / big)), max(1, round(h0 * p.work_px / big))
        col = kernels.resize_area(col, (nw, nh))
        sx, sy = nw / w0, nh / h0
        crop_box = [(crop_box[0] + 0.5) * sx - 0.5, (crop_box[1] + 0.5) * sy - 0.5,
                    (crop_box[2] + 0.5) * sx - 0.5, (crop_box[3] + 0.5) * sy - 0.5]  # fmt: skip
        ppx, ppy = (ppx + 0.5) * sx - 0.5, (ppy + 0.5) * sy - 0.5
    crop_box = np.array(crop_box)
    pp = np.array([ppx, ppy])
    if col.ndim == 3:
        crop = _shapes.Crop(gray=None, box=crop_box, params=p, pp=pp, color=col)
    else:
        crop = _shapes.Crop(gray=col, box=crop_box, params=p, pp=pp)
    return crop, (cx0, cy0), (sx, sy)


def _grasp_depth(depth, u, v, center, rim, outline, scale, p: GraspParams):
    """The grasp height per `params.depth_mode` (see GraspParams.depth_mode)."""
    if p.depth_mode == "median":
        return depth_at(depth, u, v, scale, p)
    if rim or outline is None or len(outline) < 3:
        du, dv = u, v
        if rim and p.rim_depth_inset_px > 0:
            vx, vy = center[0] - u, center[1] - v
            n = math.hypot(vx, vy)
            if n > 1e-6:
                step = min(p.rim_depth_inset_px, 0.5 * n)
                du, dv = u + vx / n * step, v + vy / n * step
        r = max(0, int(p.rim_depth_window_px) // 2)
        iu, iv = int(round(du)), int(round(dv))
        return top_surface_depth(depth, np.array([iu - r, iv - r, iu + r + 1, iv + r + 1]), depth_scale=scale, params=p)
    dd = np.asarray(depth)
    if dd.ndim < 2:
        return top_surface_depth(dd, np.zeros((1, 1), bool), (0, 0), scale, p)  # the frame's error note
    H, W = dd.shape[:2]
    (lx, ly), (hx, hy) = outline.min(axis=0).tolist(), outline.max(axis=0).tolist()
    x0, y0 = max(math.floor(lx), 0), max(math.floor(ly), 0)
    x1, y1 = min(math.ceil(hx) + 1, W), min(math.ceil(hy) + 1, H)
    if x1 <= x0 or y1 <= y0:
        return None, "depth: grasp region outside the depth frame"
    # Big outlines: every `st`-th pixel in both directions (the statistics are robust; 4x fewer pixels).
    st = 2 if (x1 - x0) * (y1 - y0) > p.depth_stride_px else 1
    mask = np.zeros(((y1 - y0 + st - 1) // st, (x1 - x0 + st - 1) // st), np.uint8)
    cv2.fillPoly(mask, [np.round((outline - (x0, y0)) * (4.0 / st)).astype(np.int32).reshape(-1, 1, 2)], 1, cv2.LINE_8, 2)
    if min(mask.shape) > 6:  # keep off the outline itself (mixed and dropped-out depth)
        mask = cv2.erode(mask, _SQUARE3)
    return top_surface_depth(dd[y0:y1:st, x0:x1:st], mask.view(bool), (0, 0), scale, p)


def _depth_and_frames(depth, u, v, center, rim, outline, camera, cam_to_robot, p: GraspParams):
    if depth is None:
        return None, None, None, None
    scale = camera.depth_scale if camera is not None else 0.001
    try:
        z, note = _grasp_depth(depth, u, v, center, rim, outline, scale, p)
    except (ValueError, TypeError, cv2.error) as e:
        return None, None, None, f"depth: {e}"
    if z is None:
        return None, None, None, note
    if camera is None:
        return z, None, None, "no camera intrinsics: camera and robot XYZ not computed"
    cam = camera.deproject(u, v, z)
    rob = None
    if cam_to_robot is not None:
        try:
            rob = camera_to_robot(cam, as_transform(cam_to_robot))
        except ValueError as e:
            return z, cam, None, str(e)
    return z, cam, rob, None


def extract_grasp(
    image: np.ndarray,
    box_xyxy: Sequence[float],
    shape: "ShapeType | str",
    depth: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
    cam_to_robot: np.ndarray | None = None,
    params: GraspParams | None = None,
    class_name: str | None = None,
) -> Grasp:
    """The grasp for one detection box.

    image: HxW or HxWxC (C = 1, 3 or 4; BGR or RGB, it is grayed), uint8,
    uint16 or float. box_xyxy: x1, y1, x2, y2 in image pixels. shape: the
    class's `ShapeType`. depth: optional HxW depth aligned with the image
    (uint16 in camera.depth_scale units, default millimetres, 0 = hole; or
    float metres). camera: intrinsics for camera-frame XYZ. cam_to_robot:
    4x4 camera-to-robot transform for robot-frame XYZ. params: tuning
    (`GraspParams`). class_name: the detector's class of the box, which the
    shipped irregular box refiner uses to tell which dish the box is meant to
    be where dishes overlap (optional: without it the refiner guesses from
    the crop). Never raises on bad data: see the module docstring.
    """
    return extract_grasp_geometry(image, box_xyxy, shape, depth, camera, cam_to_robot, params, class_name)[0]


def _shape_for(shapes: "Sequence[ShapeType | str] | dict", cid: int) -> ShapeType:
    if isinstance(shapes, dict):
        s = shapes.get(cid, shapes.get(str(cid), ShapeType.IRREGULAR))
    else:
        s = shapes[cid] if 0 <= cid < len(shapes) else ShapeType.IRREGULAR
    return ShapeType.parse(s)


def extract_grasps_geometry(
    image: np.ndarray,
    detections: Detections,
    shapes: "Sequence[ShapeType | str] | dict",
    depth: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
    cam_to_robot: np.ndarray | None = None,
    params: GraspParams | None = None,
    times_ms: list[float] | None = None,
) -> tuple[list[Grasp], list[GraspGeometry | None]]:
    """As `extract_grasps`, also returning each detection's `GraspGeometry` (for `plan_picks`).

    The box refiners' first passes over the frame's boxes run as one batch per refiner
    (`_RefinerBatch`), when the first detection that needs one asks; the grasps are the same as
    one `extract_grasp_geometry` per detection. times_ms: a list that gets each detection's
    extraction time (ms) appended, in order; the batch's time is shared out evenly over the boxes
    it ran for."""
    p = params or _DEFAULT_PARAMS
    n = len(detections)
    kinds = [_shape_for(shapes, int(detections.class_id[i])) for i in range(n)]
    names = [detections.class_name(i) for i in range(n)]
    img = np.asarray(image)
    refined = _with_refiner(kinds, p)
    batch = None
    if img.ndim in (2, 3) and img.size and refined:
        batch = _RefinerBatch(img, detections.xyxy, kinds, names, p, refined)
    grasps, geoms, spent = [], [], []
    for i in range(n):
        t0 = time.perf_counter()
        first = batch.get(i) if batch is not None else None
        g, geo = _extract(image, detections.xyxy[i], kinds[i], depth, camera, cam_to_robot, params, names[i], first)
        spent.append((time.perf_counter() - t0) * 1e3)
        grasps.append(g)
        geoms.append(geo)
    if times_ms is not None:
        if batch is not None and batch.ran:
            # the batch ran inside the first asking detection's time: each box it ran for gets its share instead
            spent[batch.asked_by] -= batch.spent_ms
            for i in batch.ran:
                spent[i] += batch.spent_ms / len(batch.ran)
        times_ms.extend(spent)
    return grasps, geoms


def extract_grasps(
    image: np.ndarray,
    detections: Detections,
    shapes: "Sequence[ShapeType | str] | dict",
    depth: np.ndarray | None = None,
    camera: CameraIntrinsics | None = None,
    cam_to_robot: np.ndarray | None = None,
    params: GraspParams | None = None,
) -> list[Grasp]:
    """One `Grasp` per detection, in order. shapes: the shape type of each class id (a list indexed
    by class id, or a dict); class ids without one are treated as irregular."""
    return extract_grasps_geometry(image, detections, shapes, depth, camera, cam_to_robot, params)[0]


def warm_up(params: GraspParams | None = None) -> float:
    """Run one extraction of every shape type on a drawn dish (with depth), so that the first real
    frame does not pay for compiling (or loading from the disk cache) the numba kernels or for opening
    the sessions of the crop networks (the centroid network, the box refiners and the stick network: a missing or broken
    model raises `CropModelError` here);
    seconds taken. Without numba it only touches OpenCV's lazy initialisation, in a few milliseconds."""
    t0 = time.perf_counter()
    img = np.full((96, 96, 3), 90, np.uint8)
    cv2.circle(img, (48, 48), 30, (220, 210, 200), -1)
    cv2.rectangle(img, (38, 38), (58, 58), (120, 60, 40), -1)
    depth = np.full((96, 96), 600, np.uint16)
    cam = CameraIntrinsics(fx=100.0, fy=100.0, cx=48.0, cy=48.0, width=96, height=96)
    for pixels in (img, img[:, :, 0], img[8:, 8:], img[8:, 8:, 0]):  # both array layouts of the area resize
        kernels.resize_area(pixels, (40, 40))
    for sel in (np.ones((4, 4), bool), np.ones((6, 6), bool)[1:5, 1:5]):  # an outline's mask, whole or clipped
        kernels.near_surface(depth[2:6, 2:6], sel, 10.0, 4.0)
    kernels.second_moments(np.zeros((5, 2), np.float32), 0.0, 0.0)  # the drawn dish is round: no axis check
    for shape in ShapeType:
        extract_grasp_geometry(img, (17.5, 17.5, 79.5, 79.5), shape, depth=depth, camera=cam, params=params)
        extract_grasp_geometry(img[:, :, 0], (17.5, 17.5, 79.5, 79.5), shape, params=params)  # gray frames
    p = params or _DEFAULT_PARAMS
    if p.use_fallbacks and p.irregular_centroid_model:  # whether or not the drawn dish needed it
        net = centroid_net.load(p.irregular_centroid_model)
        for pixels in (img, img[:, :, 0]):
            net.point(pixels, np.array([17.0, 17.0, 79.0, 79.0]))
    for shape in box_refiner.SHIPPED:
        model = box_refiner.setting(p, shape)
        if model:
            box_refiner.load(model, shape).refine_box(img, np.array([17.5, 17.5, 79.5, 79.5]))
    if p.use_fallbacks and p.irregular_stick_model and p.irregular_stick_classes:
        stick_net.load(p.irregular_stick_model).point(img, np.array([48.0, 48.0]), 45.0, np.array([17.5, 17.5, 79.5, 79.5]))
    return time.perf_counter() - t0
