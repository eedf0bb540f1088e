# vertebraflow configuration: what a run usually sets. Every other key takes its default
# from workflow/schemas/config.schema.yaml; config/README.md lists every key and its default.
vertebrae: config/vertebrae.tsv   # standard-model sheet
subjects: config/subjects.tsv     # subject sheet (personalisation), or a cohort points table
radiographs: config/radiographs.tsv  # subjects given by two radiographs (docs/radiographs.md); null: none

ingest:
  resample_uneven_slices: false  # true: resample uneven slice gaps (missing slice) instead of refusing
  correct_gantry_tilt: false     # true: resample a gantry-tilted stack (as dcm2niix) instead of refusing

resample_mm: 1.0         # isotropic grid (mm) for thresholding and meshing; null = scan grid

cdt:
  poisson_depth: 7       # surface octree depth before TetGen
  edge_length_mm: 1.2    # remesh edge before TetGen: the tets' size

decimate:
  target_vertices: 500   # vertices of the decimated model personalisation moves

material:                # bone material from the CT (Bonemat-style), for the FE export
  calibration:           # rho_ash (g/cm3) = intercept + slope * HU; phantom-less default: replace by your scanner's
    slope_g_cm3_per_hu: 0.0008
    intercept_g_cm3: 0.0

spine:
  discs: false           # true: intervertebral discs between adjacent vertebrae, in the subject's FE model
