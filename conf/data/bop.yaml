# Your own objects in the BOP layout (agpose.data.bop; the BOP toolkit's docs/bop_datasets_format.md): the scene
# folders of a BlenderProc render or a converted BOP dataset, models/ in millimetres, and categories.yaml (object
# id -> category) at the root. `python -m agpose.data.synthetic DIR --layout bop` writes a stand-in.
defaults:
  - base
  - _self_

dataset: bop
layout: agpose.data.bop.BOPLayout   # a layout of its own, by import path (no name in agpose.data.layout.LAYOUTS)
benchmark: bop
root: ${paths.data_dir}/bop
category_set: nocs                  # the categories categories.yaml maps the object ids to
num_mini_batch_per_epoch: null      # one pass over the training images per epoch
layout_options:
  train_split: train                # the folder of the training scenes (BOP: train, train_pbr, ...)
  test_split: test                  # the folder of the test scenes
  val_split: val                    # the folder that data.val_split=val validates on
  categories_file: categories.yaml  # object id -> category, relative to data.root
  min_visib_fract: 0.1              # train on instances at least this visible (scene_gt_info.json's visib_fract)
  domain: 1                         # 0: rendered images, 1: a real sensor (the loss weights per domain)
  detections: null                  # a BOP results file of 2D detections (JSON, COCO RLE masks), relative to
                                    # data.root, to test on; null: the test images' annotations are the detections
