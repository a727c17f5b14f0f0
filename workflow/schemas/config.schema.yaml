$schema: "https://json-schema.org/draft/2020-12/schema"
title: PAMAE workflow configuration
type: object
additionalProperties: false
required: [scale, published_scale, seed, tasks, eval_seed_start, phase_labels, scales, model_common, methods,
           report]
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
      randomization: {type: number, exclusiveMinimum: 0, maximum: 1, default: 1.0}
      # DART collection: std of the Gaussian noise on the executed arm actions, while the stored
      # actions are the expert's own for the states it reaches (0: plain demos)
      dart_noise: {type: number, minimum: 0, default: 0}
      layouts: {$ref: "#/$defs/layouts"}
      # a disjoint, broader demo split for pretraining only (absent: pretrain on the fine-tuning demos)
      pretrain:
        type: object
        additionalProperties: false
        required: [demos_per_task, demo_seed_start, randomization]
        properties:
          demos_per_task: {type: integer, minimum: 1}
          demo_seed_start: {type: integer, minimum: 0}
          randomization: {type: number, exclusiveMinimum: 0, maximum: 1}
          dart_noise: {type: number, minimum: 0, default: 0}
          layouts: {$ref: "#/$defs/layouts"}
  # `pamae layouts` of a demo split: the first frames of `count` episode seeds from `seed_start`
  # per task, which the grounding head co-trains on in the stage that reads that split (absent:
  # no layouts)
  layouts:
    type: object
    additionalProperties: false
    required: [count, seed_start]
    properties:
      count: {type: integer, minimum: 1}
      seed_start: {type: integer, minimum: 0}
  scale:
    type: object
    additionalProperties: false
    required: [data, model, train, eval]
    properties:
      data: {$ref: "#/$defs/data"}
      model: {$ref: "#/$defs/model"}
      train: {$ref: "#/$defs/train"}
      eval: {$ref: "#/$defs/eval"}
      # where training and evaluation jobs run (pamae train/eval --device); auto = cuda when present
      device: {enum: [auto, cpu, cuda], default: auto}
      # per rule (`default` for the rest): what a job asks a scheduler for
      resources:
        type: object
        default: {}
        propertyNames:
          enum: [default, collect, render, label, data_summary, contact_sheet, pretrain, finetune,
                 evaluate, reference, method_summary, report, params_table, figures, validation_report, video]
        additionalProperties:
          type: object
          additionalProperties: false
          properties:
            mem_mb: {type: integer, minimum: 1}
            runtime: {type: integer, minimum: 1}
            # GPUs per job and their model, as snakemake's slurm executor reads them (--gpus)
            gpu: {type: integer, minimum: 0}
            gpu_model: {type: string}
  eval:
    type: object
    additionalProperties: false
    required: [seeds, trials, execute]
    properties:
      seeds: {type: integer, minimum: 1}
      trials: {type: integer, minimum: 1}
      execute: {type: integer, minimum: 1}
      # null: the task's own horizon
      max_steps: {type: [integer, "null"], minimum: 1, default: null}
      # trials run in lockstep by one job; null: all of them
      batch: {type: [integer, "null"], minimum: 1, default: null}
  # the report's method -> label tables (report.table1, report.table2), in display order
  labels:
    type: object
    minProperties: 1
    additionalProperties: {type: string, minLength: 1}
  model:
    type: object
    additionalProperties: false
    required: [width, heads, mlp_ratio, backbone_layers, expert_layers, expert_width, image_channels, image_grid]
    properties:
      width: {type: integer, minimum: 2}
      heads: {type: integer, minimum: 1}
      mlp_ratio: {type: integer, minimum: 1}
      backbone_layers: {type: integer, minimum: 1}
      expert_layers: {type: integer, minimum: 1}
      expert_width: {type: integer, minimum: 2, multipleOf: 2}
      image_channels: {type: array, minItems: 1, items: {type: integer, minimum: 1}}
      image_grid: {type: integer, minimum: 1}
  train_stage:
    type: object
    additionalProperties: false
    required: [steps, batch_size, lr, warmup_steps]
    properties:
      steps: {type: integer, minimum: 1}
      batch_size: {type: integer, minimum: 1}
      lr: {type: number, exclusiveMinimum: 0}
      warmup_steps: {type: integer, minimum: 0}
      # exponential moving average of the weights, scored by validation and saved in model.pt
      # (0: none; pamae.training.ema)
      ema_decay: {type: number, minimum: 0, exclusiveMaximum: 1, default: 0}
  finetune_stage:
    type: object
    additionalProperties: false
    required: [steps, batch_size, lr, head_lr, backbone_lr, warmup_steps]
    properties:
      steps: {type: integer, minimum: 1}
      batch_size: {type: integer, minimum: 1}
      lr: {type: number, exclusiveMinimum: 0}
      head_lr: {type: number, exclusiveMinimum: 0}
      # full fine-tuning: the backbone trains with the action module, at this rate
      backbone_lr: {type: number, exclusiveMinimum: 0}
      # train: full fine-tuning (the protocol); frozen: a diagnostic whose backbone stays the
      # pretrained one (its context is computed once per frame and cached)
      backbone: {enum: [train, frozen], default: train}
      warmup_steps: {type: integer, minimum: 0}
      ema_decay: {type: number, minimum: 0, exclusiveMaximum: 1, default: 0}
      # pretrained: the action module starts from the pretrained dense expert (PAMAE upcycles it);
      # fresh: only the backbone is loaded, every method's action module starts from its own init
      action_init: {enum: [pretrained, fresh], default: pretrained}
  train:
    type: object
    additionalProperties: false
    required: [pretrain, finetune, weight_decay, grad_clip, checkpoint_every, log_every, validation_episodes]
    properties:
      # episodes of every fine-tuning store held out for validation L_fm (never trained on)
      validation_episodes: {type: integer, minimum: 0}
      pretrain: {$ref: "#/$defs/train_stage"}
      finetune: {$ref: "#/$defs/finetune_stage"}
      weight_decay: {type: number, minimum: 0}
      grad_clip: {type: number, exclusiveMinimum: 0}
      checkpoint_every: {type: integer, minimum: 1}
      log_every: {type: integer, minimum: 1}
      # data-parallel processes per training job (torchrun; one GPU each on cuda); batch_size
      # is the global batch and must divide evenly between them
      processes: {type: integer, minimum: 1, default: 1}
  fraction: {type: number, minimum: 0, maximum: 1}
  weight: {type: number, minimum: 0}
  # BEGIN generated: method (python -m pamae.models.schema; do not edit)
  method:
    type: object
    additionalProperties: false
    required: [kind]
    properties:
      backbone:
        enum: [pi0, pi05, pi05_zscore_actions, pi05_state_expert, pi05_fused_time, pi0_privileged,
               pi0_grounded, pi0_pointing]
        description: pi0 / pi05; the others are diagnostic variants (model_config.VARIANTS)
      kind: {enum: [dense, labeled, pamae, progress, control]}
      of: {type: string, description: "control: the trained method whose checkpoint it evaluates"}
      action_noise: {type: number, minimum: 0, description: "control: std of the arm-action noise"}
      lambda_phase: {$ref: "#/$defs/weight"}
      stage1_fraction: {$ref: "#/$defs/fraction"}
      anneal_fraction: {$ref: "#/$defs/fraction"}
      anneal_to: {$ref: "#/$defs/fraction"}
      experts: {type: integer, minimum: 3}
      top_k: {type: integer, minimum: 1}
      param_ratio: {type: number, exclusiveMinimum: 1}
      upcycle_noise: {$ref: "#/$defs/weight"}
      prior_primary: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}
      prior_secondary: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}
      lambda_b1: {$ref: "#/$defs/weight"}
      lambda_route: {$ref: "#/$defs/weight"}
      lambda_smooth: {$ref: "#/$defs/weight"}
      lambda_lb: {$ref: "#/$defs/weight"}
      lambda_progress: {$ref: "#/$defs/weight"}
      lambda_forward: {$ref: "#/$defs/weight"}
      guidance_scale: {$ref: "#/$defs/weight"}
    allOf:
      - if: {required: [kind], properties: {kind: {const: control}}}
        then: {required: [of, action_noise], propertyNames: {enum: [kind, of, action_noise]}}
        else: {required: [backbone], propertyNames: {not: {enum: [of, action_noise]}}}
      - if: {properties: {kind: {const: labeled}}}
        then: {required: [lambda_phase, stage1_fraction, anneal_fraction, anneal_to]}
      - if: {properties: {kind: {const: pamae}}}
        then:
          required: [experts, top_k, param_ratio, upcycle_noise, prior_primary, prior_secondary,
                     stage1_fraction, anneal_fraction, anneal_to, lambda_b1, lambda_phase,
                     lambda_route, lambda_smooth, lambda_lb]
      - if: {properties: {kind: {const: progress}}}
        then: {required: [lambda_progress, lambda_forward, guidance_scale]}
  # END generated: method
properties:
  scale: {type: string}
  published_scale: {type: string}
  seed: {type: integer, minimum: 0}
  tasks:
    type: array
    minItems: 1
    uniqueItems: true
    # BEGIN generated: tasks (python -m pamae.models.schema; do not edit)
    items: {enum: [cup_upright, drawer_cycle, lid_open, shelf_insert, table_cleaning]}
    # END generated: tasks
  eval_seed_start: {type: integer, minimum: 0}
  phase_labels:
    type: object
    additionalProperties: false
    required: [delta_g, delta_v, delta_c]
    properties:
      delta_g: {type: number, exclusiveMinimum: 0, exclusiveMaximum: 1}  # a drop of g_t in [0, 1]
      delta_v: {type: number, exclusiveMinimum: 0}
      delta_c: {type: number, exclusiveMinimum: 0, maximum: 1}
  scales:
    type: object
    minProperties: 1
    additionalProperties: {$ref: "#/$defs/scale"}
  model_common:
    type: object
    additionalProperties: false
    required: [horizon, max_tokens, state_bins, flow_steps]
    properties:
      horizon: {type: integer, minimum: 1}
      max_tokens: {type: integer, minimum: 1}
      state_bins: {type: integer, minimum: 2}
      flow_steps: {type: integer, minimum: 1}
      # > 0: every backbone has a grounding head trained with this weight (unused at inference)
      grounding_weight: {type: number, minimum: 0, default: 0}
  methods:
    type: object
    minProperties: 1
    propertyNames: {pattern: "^[a-z][a-z0-9_]*$"}
    additionalProperties: {$ref: "#/$defs/method"}
  # diagnostic methods (docs/diagnostics.md): `pamae train/eval --method NAME` finds them, the workflow's
  # tables and `all` never include them
  diagnostics:
    type: object
    additionalProperties: false
    properties:
      methods:
        type: object
        propertyNames: {pattern: "^[a-z][a-z0-9_]*$"}
        additionalProperties: {$ref: "#/$defs/method"}
      pi05_pretrain_steps: {type: integer, minimum: 1}  # snakemake pi05_study (diagnostics.smk)
  # the report's tables: which methods, in this order, under these names (method -> label);
  # every name must be a method of `methods:`
  report:
    type: object
    additionalProperties: false
    required: [table1, table2]
    properties:
      table1: {$ref: "#/$defs/labels"}  # Table I: one row per method
      table2: {$ref: "#/$defs/labels"}  # Table II: one column per method
      # Table I's reference rows below the methods (pamae.evaluation.references), reference -> label, in order
      references:
        type: object
        default: {}
        propertyNames: {enum: [expert, replay]}
        additionalProperties: {type: string, minLength: 1}
      # the competence ladder (workflow/rules/competence.smk): PAMAE(pi0) - pi0 also at these
      # multiples of the scale's fine-tuning steps (below 1: shorter, above: longer; 1 is the
      # workflow's own fine-tunes); none: competence.csv has the full budget alone
      competence_fractions:
        type: array
        uniqueItems: true
        default: []
        items: {type: number, exclusiveMinimum: 0}
  # optional: absent (or without methods), the `videos` target has nothing to make
  videos:
    type: object
    additionalProperties: false
    default: {}
    properties:
      methods: {type: array, uniqueItems: true, items: {type: string}, default: []}
      size: {type: integer, minimum: 16, maximum: 1024, default: 128}
      fps: {type: number, exclusiveMinimum: 0, default: 20.0}
