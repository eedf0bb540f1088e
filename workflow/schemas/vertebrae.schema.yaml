$schema: "https://json-schema.org/draft/2020-12/schema"
description: one row per standard vertebra model (config/vertebrae.tsv)
type: object
properties:
  level:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9.-]*$"
    description: vertebra id (e.g. L3); used in output paths, so no path separators, spaces or underscores
  dicom:
    type: string
    minLength: 1
    description: folder holding the CT DICOM series
  series_uid:
    type: string
    pattern: "^([0-9]+\\.)*[0-9]+$"
    description: SeriesInstanceUID to use when the folder holds several series
  label_map:
    type: string
    description: optional label map on the CT's frame that isolates this vertebra
  label:
    type: integer
    minimum: 1
    description: the vertebra's value in label_map
  crop_mm:
    type: string
    minLength: 1
    description: >
      region xmin,xmax,ymin,ymax,zmin,zmax in patient mm (LPS), used without a label map: six finite
      numbers with min < max per axis (checked by vertebraflow.workflow.sheets.parse_crop_box); the vertebra whose
      body is nearest the box centre (or seed_mm) is kept and cut from its neighbours at the discs and facet
      joints; without label_map and crop_mm the whole series is taken and its largest bone object kept
  seed_mm:
    type: string
    description: >
      optional point x,y,z (patient mm, LPS) in or near the wanted vertebra's body, used with crop_mm when
      the box holds parts of its neighbours (default: the box centre, which often falls in the canal; the
      vertebra whose body is nearest the seed is kept)
  landmarks:
    type: string
    description: optional file (CSV landmark,x,y,z or 3D Slicer .mrk.json) that replaces the detected control points
required: [level, dicom]
dependentRequired:
  label_map: [label]
  label: [label_map]
