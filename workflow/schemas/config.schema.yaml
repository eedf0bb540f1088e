$schema: "https://json-schema.org/draft/2020-12/schema"
description: >
  vertebraflow configuration. Missing keys are filled with these defaults when the
  workflow starts (snakemake.utils.validate with set_default).
type: object
additionalProperties: false
properties:
  vertebrae:
    type: string
    default: config/vertebrae.tsv
    description: standard-model sheet (TSV); relative paths inside it are relative to the working directory
  subjects:
    type: string
    default: config/subjects.tsv
    description: >
      subject sheet (TSV subject, level, control_points: one file per subject and level) or one cohort points
      table (TSV or CSV subject, level, landmark, x, y, z, optional coordinate_system LPS|RAS), told apart by their
      columns (docs/cohorts.md)
  cohort:
    type: object
    default: {}
    additionalProperties: false
    description: personalisation of many subjects (docs/cohorts.md)
    properties:
      batch_size:
        type: integer
        minimum: 1
        maximum: 100000
        default: 200
        description: >
          subjects personalised in one job (results/cohort/batches/{batch}), in sheet order; 200 keeps a batch's
          fixed cost (start-up, imports, reading the standard models: 3-9 s) at 1-3 % of its work and 10,000
          subjects in 50 jobs, while appending subjects reruns at most one earlier batch (docs/cohorts.md)
      outputs:
        type: array
        items:
          enum: [tables, meshes, spine, picture, fe, viewer]
        uniqueItems: true
        minItems: 1
        default: [tables, meshes, spine, picture, fe, viewer]
        description: >
          per-subject outputs of a run: tables (its rows of results/tables/deformation.tsv and indices.tsv, always
          made), meshes, spine, picture, fe, viewer. Above subject_jobs_up_to subjects the batches write them,
          else each subject's own jobs (docs/cohorts.md). Any subject's other outputs can still be asked for by
          target
      subject_jobs_up_to:
        type: integer
        minimum: 0
        default: 50
        description: >
          cohorts of at most this many subjects write their heavy outputs in per-subject jobs (personalise,
          fe_subject, viewer_subject: every file a declared output, the pictures and viewers in the report); larger
          ones have each batch write its subjects' files (listed in results/cohort/batches/{batch}/files.tsv), so a
          subject is computed once and 10,000 subjects stay 50 jobs
  radiographs:
    type: ["string", "null"]
    default: config/radiographs.tsv
    description: >
      sheet (TSV) of subjects given by a frontal and a lateral radiograph (annotations and geometry, see
      docs/radiographs.md and workflow/schemas/radiographs.schema.yaml); null: none
  radiography:
    type: object
    default: {}
    additionalProperties: false
    properties:
      max_ray_gap_mm:
        type: number
        exclusiveMinimum: 0
        default: 4.0
        description: >
          a point whose frontal and lateral rays pass each other farther apart than this is refused (a wrong
          correspondence or patient motion); about five times the ray gap the annotation noise gives
      sigma_px:
        type: number
        exclusiveMinimum: 0
        default: 1.0
        description: annotation uncertainty (pixels, 1 sd per axis) where the annotations give no sigma_px
  ingest:
    type: object
    default: {}
    additionalProperties: false
    properties:
      resample_uneven_slices:
        type: boolean
        default: false
        description: >
          false (default) refuses a series with uneven slice gaps (missing slice, mixed gaps) naming the
          positions; true resamples it along the slice normal onto a uniform grid whose step is the median
          gap (first and last slices on the grid), each new slice linearly interpolated between its two
          neighbouring slices (rounded to whole HU); geometry.json keeps the original positions
      correct_gantry_tilt:
        type: boolean
        default: false
        description: >
          false (default) refuses a gantry-tilted (sheared) series naming the tilt; true resamples it onto an
          orthogonal grid as dcm2niix does (each slice shifted in its plane by its drift, linear interpolation,
          grid widened, new voxels = the darkest value); geometry.json records the tilt and the method
      keep_series_description:
        type: boolean
        default: false
        description: >
          false (default) leaves the free-text SeriesDescription out of geometry.json, logs and messages (DICOM's
          de-identification profile removes it; only technical series fields are written); true copies it
      max_slice_mb:
        type: number
        exclusiveMinimum: 0
        maximum: 4096
        default: 64
        description: >
          largest decoded size (MB) one DICOM file may declare (Rows x Columns x frames x bits), checked on its
          header before any pixel data or deflated dataset is inflated; 64 MB holds a 4096 x 4096 16-bit slice
      max_series_mb:
        type: ["number", "null"]
        exclusiveMinimum: 0
        default: null
        description: >
          largest HU volume (MB) of a series, checked on its headers before decoding; null (default) is what the
          ingest job's declared memory holds (the rule declares 300 MB + 3.3 x 3.5 x the size of the series'
          files, at least 2000 MB: a series compressed up to 3.5x fits)
  roi:
    type: object
    default: {}
    additionalProperties: false
    properties:
      margin_mm:
        type: number
        minimum: 0
        maximum: 100
        default: 10
        description: margin around the label's bounding box when a label map isolates the vertebra
  resample_mm:
    type: ["number", "null"]
    minimum: 0.25
    maximum: 5
    default: 1.0
    description: "isotropic voxel size (mm, 0.25-5; finer multiplies the vertebra's voxels by 1/size^3) the HU volume is resampled to before thresholding and meshing; null keeps the scan's grid"
  segmentation:
    type: object
    default: {}
    additionalProperties: false
    properties:
      levels:
        type: integer
        minimum: 1
        maximum: 8
        default: 5
        description: number of multilevel Otsu thresholds (the paper uses 5)
      bone_classes:
        type: integer
        minimum: 1
        maximum: 8
        default: 3
        description: how many of the top multilevel Otsu classes are bone
      label_dilation_mm:
        type: number
        minimum: 0
        maximum: 20
        default: 3
        description: how far the thresholded bone may extend beyond the reference label's region
      strict:
        type: boolean
        default: false
        description: >
          false (default) writes a flagged standard model with a warning in the job log and its reasons in the
          quality column of results/tables/mesh_comparison.tsv; true refuses it (the segment or marching_cubes job
          fails naming the reasons: body not solid, mask on a face of the region, volume far from the label's,
          surface genus or components)
      prior:
        type: object
        default: {}
        additionalProperties: false
        description: >
          the shape prior of crop-box and whole-scan rows (docs/segmentation-low-density.md): a reference vertebra
          (CT + label map) registered onto the region says where the interior is, so an osteoporotic body (40-120 HU)
          is solid (whole scan, osteoporotic L1-L5: Dice 0.87-0.91 against 0.58-0.70 from the HU alone); ~3-6 s per
          model. The reference vertebra is the row's own level when the reference holds it complete, else the
          nearest level in anatomical order (ties: the caudal one), never the row's own level when the row is the
          reference scan (the same grid: it would be registered onto itself). Label-mode rows never use it
        properties:
          use:
            enum: [auto, always, never]
            default: auto
            description: >
              auto (default): crop-box and whole-scan rows use it when a reference level is near theirs (else the HU
              alone, with a warning and the reason in segmentation.json); always: such a row fails its segment job
              instead; never: the HU alone (the threshold method)
          ct:
            type: string
            minLength: 1
            default: data/ct/lumbar_ct_dicom
            description: the reference CT, a DICOM folder or a volume file (NIfTI, NRRD) in HU
          label_map:
            type: string
            minLength: 1
            default: data/ct/lumbar_ct_labels.nii.gz
            description: the reference's label map (its vertebrae labelled, on the reference CT's frame)
          labels:
            type: string
            minLength: 1
            default: data/ct/lumbar_ct_labels.tsv
            description: "TSV with columns label and name naming the label map's levels (L3 or vertebrae_L3); other names are ignored"
          max_levels_apart:
            type: integer
            minimum: 0
            maximum: 24
            default: 1
            description: >
              the reference level may be at most this many levels from the row's (0: the same level only); a lumbar
              reference is no shape for a cervical vertebra
  marching_cubes:
    type: object
    default: {}
    additionalProperties: false
    properties:
      smoothing_iterations:
        type: integer
        minimum: 0
        maximum: 1000
        default: 20
        description: windowed-sinc smoothing iterations (1000 takes ~1.5 s on a lumbar vertebra; 1e9 aborted VTK with std::bad_alloc)
      passband:
        type: number
        exclusiveMinimum: 0
        maximum: 2
        default: 0.02
        description: >
          windowed-sinc pass band (lower is smoother); with 20 iterations, Slicer's smoothing with twice its pass
          band, which shrinks 3 mm vertebrae less and leaves no visible staircase (docs/tuning.md, "Marching cubes")
  cdt:
    type: object
    default: {}
    additionalProperties: false
    properties:
      poisson_depth:
        type: integer
        minimum: 4
        maximum: 12
        default: 7
        description: screened Poisson octree depth; 7 (finest cell no larger than a 1 mm voxel) keeps the CDT boundary within 0.36-0.88 mm of the marching-cubes surface on the six bundled levels in ~1.5-1.9 s (9 takes ~7-9 s; 9-12 took 30-43 s and 0.5-0.65 GB for the whole CDT of L3 at load ~4)
      edge_length_mm:
        type: number
        minimum: 0.4
        maximum: 10
        default: 1.2
        description: "isotropic remesh edge before TetGen; 1.2 mm halves TetGen's time against 1.0 (21-26k boundary faces, 74-93k tets) with the same worst surface error (benchmarks/bench_cdt.py); bounds 0.4-10 mm (L3 at load ~4: 1.2 mm 6.4 s / 0.4 GB, 0.6 mm 25 s / 0.75 GB, 0.4 mm 64 s / 1.3 GB; 1e-6 ran without end)"
      quality:
        type: number
        minimum: 1.0
        maximum: 10
        default: 1.5
        description: TetGen radius-edge ratio bound (switch q, with a 15 deg minimum dihedral target; 1.0 took 9.7 s on L3, 1.5 6.4 s)
      engine:
        enum: [tetgen, tetwild]
        default: tetgen
        description: >
          tetgen (default): TetGen's constrained quality Delaunay tetrahedralization, and fTetWild (pytetwild)
          instead for a surface on which TetGen fails (cdt.json says engine and tetgen_error); tetwild: fTetWild
          always (slower, boundary within its envelope, not bitwise repeatable; docs/fe-export.md, "Meshing engines")
  decimate:
    type: object
    default: {}
    additionalProperties: false
    properties:
      target_vertices:
        type: integer
        minimum: 20
        maximum: 100000
        default: 500
        description: vertices of the decimated model (a target above the surface's own count keeps it, 1.6 s on L3)
  material:
    type: object
    default: {}
    additionalProperties: false
    description: >
      Bone material of the FE export, as Bonemat does (Taddei et al. 2004, 2007): per element the HU volume is
      sampled at quadrature points (trilinear, patient space), HU -> ash density -> wet apparent density ->
      Young's modulus; elements are binned into materials (docs/fe-export.md, "Bone material")
    properties:
      calibration:
        type: object
        default: {}
        additionalProperties: false
        properties:
          slope_g_cm3_per_hu:
            type: number
            minimum: 0.0001
            maximum: 0.005
            default: 0.0008
            description: >
              rho_ash = intercept + slope * HU (g/cm3). Default phantom-less and not patient-specific: 1 HU taken as
              1 mg/cm3 K2HPO4, i.e. 0.8 mg/cm3 hydroxyapatite (K2HPO4/HA 0.81-0.86, Goodsitt 1992); replace by a
              phantom or internal calibration when one is available. Bounds 0.1-5 mg/cm3 per HU: phantom
              calibrations of clinical CT fall near 0.6-1.2 (docs/material-bounds.md)
          intercept_g_cm3:
            type: number
            minimum: -0.1
            maximum: 0.1
            default: 0.0
            description: >
              ash density at 0 HU (water, no mineral); within +-0.1 g/cm3 (phantom intercepts are a few tens of
              mg/cm3 at most; with the default slope -0.1 already floors bone below 125 HU)
      ash_to_apparent:
        type: number
        minimum: 0.3
        maximum: 0.8
        default: 0.6
        description: >
          rho_app = rho_ash / this (ash fraction of wet apparent density, 0.6, as Schileo et al. 2008 measured,
          0.598; bounds 0.3-0.8, docs/material-bounds.md)
      law:
        type: object
        default: {}
        additionalProperties: false
        properties:
          coefficient_mpa:
            type: number
            minimum: 500
            maximum: 50000
            default: 4730
            description: >
              E = coefficient * rho_app^exponent (MPa, rho_app g/cm3): Morgan et al. 2003, vertebral trabecular
              bone. Bounds 500-50000 MPa, the modulus of bone of 1 g/cm3 under the published laws (about 1000-15500
              MPa: Helgason et al. 2008; Morgan et al. 2003) with room either side (docs/material-bounds.md)
          exponent:
            type: number
            minimum: 1
            maximum: 3
            default: 1.56
            description: >
              bounds 1-3: the published density-modulus laws range from linear (Kopperdahl and Keaveny 1998) to cubic
              (Carter and Hayes 1977); Morgan et al. 2003 found 1.49-2.18 across sites, Keller 1994 1.6-2.6
      cortical:
        type: object
        default: {}
        additionalProperties: false
        description: an optional separate law for elements at or above a density (the cortical shell)
        properties:
          threshold_g_cm3:
            type: ["number", "null"]
            minimum: 0.3
            maximum: 2.5
            default: null
            description: apparent density from which the cortical law applies; null (default) = no separate law
          coefficient_mpa:
            type: number
            minimum: 500
            maximum: 50000
            default: 4730
            description: bounds as law.coefficient_mpa
          exponent:
            type: number
            minimum: 1
            maximum: 3
            default: 1.56
            description: bounds as law.exponent
      max_modulus_mpa:
        type: ["number", "null"]
        minimum: 1000
        maximum: 35000
        default: 17000
        description: >
          cap on the modulus (MPa); 17 GPa, cortical bone's longitudinal modulus (Reilly and Burstein 1975); null =
          none. Bounds 1-35 GPa: below, trabecular bone itself is capped; above, stiffer than any bone
      min_density_g_cm3:
        type: number
        minimum: 0.001
        maximum: 0.3
        default: 0.01
        description: >
          floor of the apparent density at every sample (non-positive densities of fat, marrow and the partial-volume
          rim); 0.001-0.3 g/cm3 (above 0.3 real trabecular bone is floored; below 0.001 the modulus underflows)
      poisson_ratio:
        type: number
        exclusiveMinimum: -1
        exclusiveMaximum: 0.5
        default: 0.3
      average:
        enum: [modulus, density]
        default: modulus
        description: element modulus = mean of the samples' moduli (Bonemat V3, Taddei et al. 2007) or the law at the mean density (V2)
      points_per_edge:
        type: integer
        minimum: 1
        maximum: 6
        default: 2
        description: quadrature points per edge of each tetrahedron (n^3 points, exact to degree 2n-1; 1 = the centroid)
      bins:
        type: integer
        minimum: 10
        maximum: 10000
        default: 50
        description: >
          number of materials the elements are binned into (by modulus, over a whole model); at least 10: the
          moduli span three to four decades, and fewer bins merge trabecular and cortical bone
      bin_spacing:
        enum: [log, linear]
        default: log
        description: bin edges equally spaced in log(E) (the same relative step everywhere) or in E
      conserve_mass:
        type: boolean
        default: false
        description: >
          false (default): a personalised element keeps its standard element's density and modulus (density is a
          tissue property); true: density scaled by the element's volume change (mass kept), modulus by the law
  spine:
    type: object
    default: {}
    additionalProperties: false
    description: the stacked spine of each subject (results/subjects/{subject})
    properties:
      discs:
        type: boolean
        default: false
        description: >
          false (default): the vertebrae only. true: an intervertebral disc between each two adjacent personalised
          vertebrae of a subject (levels adjacent in anatomical order), the closed volume between the upper one's
          inferior and the lower one's superior end plate, tetrahedralised by TetGen and touching neither bone
          (results/subjects/{subject}/discs/{upper}_{lower}.vtu, discs.tsv, discs.png; vertebraflow.spine.discs); the
          subject's FE files get a part disc_{upper}_{lower} per disc with spine.disc.material, and its viewer shows
          them. A pair without room for a disc (end plates overlapping, a level missing between them) is a warning
          and a discs.tsv row, not a failure. Off by default because the disc is a geometric approximation with a
          placeholder material and is not tied to the bone (docs/fe-export.md, "Intervertebral discs")
      disc:
        type: object
        default: {}
        additionalProperties: false
        properties:
          gap_mm:
            type: number
            minimum: 0.05
            maximum: 2
            default: 0.3
            description: >
              clearance (mm) of the disc from each end plate along the disc axis, beyond the nearest bone within
              each disc vertex's longest edge (which keeps its triangles clear of the bone, not only its vertices);
              covers the 0.5 mm sampling of the end plates
          inset_mm:
            type: number
            minimum: 0
            maximum: 10
            default: 1.0
            description: how far (mm) the disc's outline stays inside the region where both end plates face it
          edge_length_mm:
            type: number
            minimum: 0.5
            maximum: 5
            default: 1.2
            description: target edge (mm) of the disc's surface triangles (as cdt.edge_length_mm for the vertebrae)
          material:
            type: object
            default: {}
            additionalProperties: false
            description: >
              the disc's one fixed material in the FE files. Default: linear elastic annulus ground substance,
              E 4.2 MPa, nu 0.45 (Shirazi-Adl et al. 1986, Spine 11:914; reused by many lumbar FE models), without the
              annulus fibres or a nucleus: a placeholder for FE users to replace (docs/fe-export.md)
            properties:
              name:
                type: string
                pattern: "^(?!bone_)[A-Za-z][A-Za-z0-9_]*$"
                default: disc
                description: material name in the .inp/.feb (and materials.tsv); not bone_* (the bone materials' names)
              modulus_mpa:
                type: number
                exclusiveMinimum: 0
                default: 4.2
              poisson_ratio:
                type: number
                exclusiveMinimum: -1
                exclusiveMaximum: 0.5
                default: 0.45
              density_g_cm3:
                type: number
                exclusiveMinimum: 0
                default: 1.0
                description: only for dynamics or gravity (water-like)
  fe:
    type: object
    default: {}
    additionalProperties: false
    properties:
      formats:
        type: array
        items:
          enum: [inp, msh, feb]
        uniqueItems: true
        minItems: 1
        default: [inp, msh, feb]
        description: FE files written for each standard model and subject (Abaqus/CalculiX, Gmsh, FEBio)
  kriging:
    type: object
    default: {}
    additionalProperties: false
    properties:
      drift:
        enum: [constant, linear, quadratic]
        default: constant
        description: >
          drift c(x) of the paper's eq. 10 (quadratic needs >= 10 control points). constant (with
          prealign rigid) makes the far parts follow the rigid map of the points instead of an affine
          map extrapolated from them: on adjacent lumbar levels, six points, mean surface distance
          1.14-2.04 mm (mean 1.55) against 1.21-2.13 mm (1.67) with a linear drift (docs/personalisation.md, "Accuracy against real shapes")
      kernel:
        enum: [linear, cubic, thin_plate_spline]
        default: linear
        description: "K(h): h (the paper), h^3, or h^2 log h"
      nugget:
        type: number
        minimum: 0
        default: 0.0
        description: smoothing; 0 interpolates the control points exactly
      prealign:
        enum: [none, rigid, similarity]
        default: rigid
        description: >
          the field is this least-squares map of the standard's points onto the subject's plus the
          kriging of what it leaves at the points; none = the kriging alone (the paper). With a
          linear drift all three are the same field
  accuracy:
    type: object
    default: {}
    additionalProperties: false
    description: personalisation accuracy against real shapes (results/tables/personalisation_accuracy.tsv)
    properties:
      all_pairs:
        type: boolean
        default: false
        description: false compares adjacent levels of a scan (both directions); true every ordered pair of its levels
      trials:
        type: integer
        minimum: 1
        maximum: 1000
        default: 20
        description: seeded noise trials per noise level (noise 0 is one trial)
      noise_mm:
        type: array
        items:
          type: number
          minimum: 0
          maximum: 50
        minItems: 1
        default: [0, 1, 2]
        description: Gaussian sigma per axis (mm) added to the target's control points
      samples:
        type: integer
        minimum: 50
        maximum: 100000
        default: 500
        description: points sampled (area-weighted, seeded) on each surface for the symmetric surface distance
      seed:
        type: integer
        minimum: 0
        default: 0
        description: seed of the noise and of the surface samples
  virtual_test:
    type: object
    default: {}
    additionalProperties: false
    description: >
      virtual compression test of each standard level (workflow/rules/virtual_test.smk,
      docs/fe-virtual-test.md): results/tables/virtual_test.tsv
    properties:
      displacement_mm:
        type: number
        exclusiveMinimum: 0
        maximum: 5
        default: 0.1
        description: >
          displacement of the superior end plate along -superior (the solution is linear:
          stiffness and strength do not depend on it; the strain picture shows it)
      yield_strain_compression:
        type: number
        exclusiveMinimum: 0
        maximum: 0.1
        default: 0.0077
        description: apparent compressive yield strain of vertebral trabecular bone (Morgan and Keaveny 2001)
      yield_strain_tension:
        type: number
        exclusiveMinimum: 0
        maximum: 0.1
        default: 0.0070
        description: apparent tensile yield strain of vertebral trabecular bone (Morgan and Keaveny 2001)
      critical_fraction:
        type: number
        exclusiveMinimum: 0
        exclusiveMaximum: 1
        default: 0.02
        description: >
          strength = the load at which this fraction of the body's bone volume exceeds a yield
          strain (Pistoia et al. 2002 use 2 %)
      element:
        enum: [C3D10, C3D4]
        default: C3D10
        description: >
          tets of the tested model: C3D10 (quadratic, mid-edge nodes added to the workflow's
          mesh; within 0.5 % of the mesh-converged stiffness on L5, 55-62 s per level, 4 GB) or
          C3D4 (linear, the ready-to-run file's; 4-8 % stiffer, 6-7 s per level; docs/fe-virtual-test.md)
      subjects:
        type: boolean
        default: false
        description: >
          also test each subject's personalised vertebrae, one by one
          (results/subjects/{subject}/virtual_test.tsv)
