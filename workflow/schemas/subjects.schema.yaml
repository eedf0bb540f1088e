$schema: "https://json-schema.org/draft/2020-12/schema"
description: one row per personalised vertebra (config/subjects.tsv)
type: object
properties:
  subject:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9_.-]*$"
    description: subject id; used in output paths, so no path separators or spaces
  level:
    type: string
    pattern: "^[A-Za-z0-9][A-Za-z0-9.-]*$"
    description: a level of the standard-model sheet whose model is personalised
  control_points:
    type: string
    minLength: 1
    description: the subject's six final control points (CSV landmark,x,y,z or 3D Slicer .mrk.json; patient mm)
required: [subject, level, control_points]
