$schema: "https://json-schema.org/draft/2020-12/schema"
title: PAMAE workflow configuration
type: object
additionalProperties: false
required: [scale, tasks, eval_seed_start, phase_labels, scales]
$defs:
  data:
    type: object
    additionalProperties: false
    required: [demos_per_task, demo_seed_start, max_attempts_factor, image_size]
    properties:
      demos_per_task: {type: integer, minimum: 1}
      demo_seed_start: {type: integer, minimum: 0}
      max_attempts_factor: {type: number, minimum: 1}
      image_size: {type: integer, minimum: 16, maximum: 1024}
  scale:
    type: object
    additionalProperties: false
    required: [data]
    properties:
      data: {$ref: "#/$defs/data"}
properties:
  scale: {type: string}
  tasks:
    type: array
    minItems: 1
    uniqueItems: true
    items: {enum: [table_cleaning, drawer_cycle, lid_open, shelf_insert, cup_upright]}
  eval_seed_start: {type: integer, minimum: 0}
  phase_labels:
    type: object
    additionalProperties: false
    required: [delta_g, delta_v, delta_c]
    properties:
      delta_g: {type: number, exclusiveMinimum: 0}
      delta_v: {type: number, exclusiveMinimum: 0}
      delta_c: {type: number, exclusiveMinimum: 0, maximum: 1}
  scales:
    type: object
    minProperties: 1
    additionalProperties: {$ref: "#/$defs/scale"}
