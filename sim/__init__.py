"""The synthetic cold-store warehouse: stacked-carton stereo scenes with exact ground truth.

numpy and OpenCV only (never torch). Modules:
  rig       the stereo rig (a ZED 2i by default) and its true calibration
  boards    checkerboard and ChArUco calibration pairs seen by the rig
  textures  procedural cardboard, labels, tape, wrap, crates, bags
  scene     the stack generator: cartons, pallet, rack, hard negatives, as planar quads
  render    the z-buffered quad renderer and the per-carton ground truth
  effects   cold-store conditions: haze, low light, glare, condensation, blur, sensor noise
  dataset   the YOLO-format dataset writer
  preview   the contact sheet with the truth boxes drawn
  live      the live camera source for the loop, a stack that changes as cartons are picked
"""
