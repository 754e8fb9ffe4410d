# Supplement "Downstream SfM" (Tab. colmap): Co-VGGT scores as COLMAP's pair-selection
# front end on 20 Gibson scenes, top-30% of the N(N-1)/2 pairs per scene.
#
# NOT a LightningCLI config: run it with the SfM tool (recipe: docs/reproduce.md, "Downstream SfM"):
#   python -m covis_lightning.sfm compare --config experiments/sfm_gibson20.yaml --dry-run \
#       --export-scenes runs/sfm_gibson20/scenes      # the scene table; one photo folder per scene
#   python -m covis_lightning fit -c experiments/sfm_gibson20_head.yaml
#   for d in runs/sfm_gibson20/scenes/*/; do python -m covis_lightning predict -c experiments/sfm_gibson20_head.yaml \
#       --ckpt_path RUN/checkpoints/best-epochNNN.ckpt --model.predict_candidates all \
#       --data.predict_folder "$d" --model.predict_dir runs/predict_gibson20; done
#   python -m covis_lightning.sfm compare --config experiments/sfm_gibson20.yaml \
#       --scenes runs/sfm_gibson20/scenes/*/ --scene-grouping graph --scores runs/predict_gibson20
# Options after --config override the values below (keys = the tool's long options, as -c in the main CLI).
#
# Which 20 scenes: the paper does not list them. We take the benchmark's own Gibson TEST
# base scenes (covis_lightning.data.splits.BENCHMARK_GIBSON_TEST_SCENES), floor 0 of each. 17 are
# in the research code's TRAIN split, so the head is trained under the benchmark protocol
# (sfm_gibson20_head.yaml: train/val exclude all 20).
# A scene is ALL views of the floor: the union of its graphs' views over the 5 versions, byte-identical
# images once (scene_grouping: floor). One graph (8 views) cannot reach the paper's 12.8 +- 6.9
# registered images under exhaustive matching; the floor is the largest grouping the layout supports
# whose views share one building level (the dry run prints the counts).
# The root is the one docs/reproduce.md creates (data/covision/gvgg = COVIS_GIBSON_ROOT).
scenes:
  - data/covision/gvgg/temp/More_vis # every {Scene}-{v}/{floor}/saved_obs below it
scene_grouping: floor
scene_filter: [Sumas_floor0, Roxboro_floor0, Eudora_floor0, Arkansaw_floor0, Convoy_floor0,
               Ribera_floor0, Sanctuary_floor0, Silas_floor0, Bowlus_floor0, Cooperstown_floor0,
               Delton_floor0, Rancocas_floor0, Mesic_floor0, Eagerville_floor0, Goffs_floor0,
               Bolton_floor0, Mosinee_floor0, Avonia_floor0, Anaheim_floor0, Azusa_floor0]
out: runs/sfm_gibson20
budget: 0.3                           # top-30% of all pairs, as in the paper
policy: topk_percent                  # every method's selection; [topk_percent, mst_budget] adds the spanning-tree rows
methods: [exhaustive, random, covggt, retrieval]
seed: 0                               # random baseline (per scene: seed + CRC32(scene))
# COLMAP: its own defaults (SIMPLE_RADIAL, 15 inliers, min_model_size 10, 8192 features, 3200 px)
# except two departures the renders need (docs/reproduce.md, section 6, gives the reasons):
camera_mode: single                   # one shared camera: every view comes from the same simulated pinhole
camera_model: SIMPLE_RADIAL           # COLMAP's default model
hfov_deg: 90                          # focal prior from the simulator's 90 deg hfov: the PNGs carry no EXIF
min_num_inliers: 15                   # COLMAP's default; the verification-ratio threshold of the table
min_model_size: 10                    # COLMAP's default (a floor has ~40 views; the tool's own default is 3)
# Retrieval baseline: the paper's row is NetVLAD, which cannot run here (no package on the
# registries this project may use ships NetVLAD weights; the usual implementations download them
# at run time). This row is "pooled-VGGT retrieval": cosine of zero-shot mean-pooled VGGT-1B
# tokens, i.e. the SAME backbone Co-VGGT reads, so it is a stronger, correlated baseline rather
# than NetVLAD's independent descriptor. Without backbone_weights, "auto" falls back to an RGB
# colour histogram (weaker than NetVLAD) and the report names the descriptor either way.
retrieval: auto
backbone_preset: vggt-1b
backbone_weights: null                # e.g. facebook/VGGT-1B or a local .safetensors
backbone_layer: null                  # null = last aggregator layer
