import dataclasses
import inspect
from pathlib import Path

import pytest
import yaml

from depthstream.config import (
    LEGACY_OBJECTIVE_FIELDS,
    OBJECTIVE_CONFIGS,
    PART_ARGS,
    ConfigError,
    EndoscopicObjectiveConfig,
    MonocularObjectiveConfig,
    StereoObjectiveConfig,
    SupervisedObjectiveConfig,
    from_dict,
    load_config,
    parse_override,
    save_config,
    to_dict,
)
from depthstream.training.trainer import lr_factor

CONFIGS = Path(__file__).parents[1] / "configs"


def _lr(cfg) -> list[float]:
    """The learning rate of every epoch of ``cfg``'s run."""
    return [cfg.optim.lr * lr_factor(e, cfg.optim) for e in range(cfg.train.epochs)]


def test_defaults_are_the_papers():
    cfg = load_config()
    assert cfg.optim.lr == 1e-4 and cfg.optim.lr_decay == 0.96
    assert isinstance(cfg.objective, SupervisedObjectiveConfig)
    assert cfg.objective.smoothness_weight == 1e-3
    assert (cfg.data.augment.brightness, cfg.data.augment.hue) == (0.2, 0.1)
    assert (cfg.model.min_depth, cfg.model.max_depth) == (0.1, 100.0)


def test_each_objective_has_its_papers_defaults():
    # monodepth2 options.py: SSIM weight 0.85 (layers.py compute_reprojection_loss), disparity_smoothness 1e-3
    mono = load_config(None, ["objective.name=monocular"]).objective
    assert mono == MonocularObjectiveConfig("monocular", 0.85, 1e-3, True, "resnet18", "none")
    # monodepth monodepth_main.py: alpha_image_loss 0.85, disp_gradient_loss_weight 0.1, lr_loss_weight 1.0
    stereo = load_config(None, ["objective.name=stereo"]).objective
    assert stereo == StereoObjectiveConfig("stereo", 0.85, 1.0, 0.1, 1.0, 0.3)
    # the endoscopic paper's training paragraph (α, λ1-3) and AF-SfMLearner options.py (position_smoothness 1e-3)
    endo = load_config(None, ["objective.name=endoscopic"]).objective
    assert (endo.ssim_weight, endo.lambdas, endo.position_smoothness) == (0.85, [0.1, 0.01, 0.001], 1e-3)
    assert {n: {f.name for f in dataclasses.fields(c)} for n, c in OBJECTIVE_CONFIGS.items()} == {
        "supervised": {"name", "depth_loss", "smoothness_weight"},
        "stereo": {"name", "ssim_weight", "appearance_weight", "smoothness_weight", "lr_consistency_weight",
                   "disparity_scale"},
        "monocular": {"name", "ssim_weight", "smoothness_weight", "automasking", "automask_start_epoch", "pose_encoder",
                      "pose_pretrained"},
        "endoscopic": {"name", "ssim_weight", "pose_encoder", "pose_pretrained", "appearance", "correspondence",
                       "lambdas", "level_weights", "position_smoothness"},
    }


def test_overrides_nested_and_typed():
    cfg = load_config(None, ["optim.lr=2e-4", "data.frame_offsets=[0,-1,1]", "train.amp=true",
                             "model.bottleneck=recurrent", "model.bottleneck_args={kernel_size: 1}",
                             "model.bottleneck_args.h0_trainable=false", "optim.step_size=none"])
    assert cfg.optim.lr == pytest.approx(2e-4)
    assert cfg.data.frame_offsets == [0, -1, 1]
    assert cfg.train.amp is True
    assert cfg.model.bottleneck_args == {"kernel_size": 1, "h0_trainable": False}  # only the keys given
    assert cfg.optim.step_size is None
    assert parse_override("a.b=1") == {"a": {"b": 1}}


ALL_FIELDS = "(fields: automask_start_epoch, automasking, name, pose_encoder, pose_pretrained, smoothness_weight, ssim_weight)"


@pytest.mark.parametrize(
    "override, words",
    [
        ("optim.lrr=1", "override 'optim.lrr=1': unknown config key 'optim.lrr', which is not a field of 'optim'"),
        ("train.epochs=ten", "'train.epochs' must be an integer"),
        ("train.amp=3", "'train.amp' has the wrong type"),
        ("eval.crop=middle", "'eval.crop' is 'middle'"),
        ("data.height=100", "'data.height' must be a positive multiple of 32"),
        ("noequals", "must look like key=value"),
        ("objective.lambdas=[1,2,3]", f"'objective.lambdas', which is not a field of the monocular objective {ALL_FIELDS}"),
        ("objective.name=mono", "'objective.name' is 'mono'; choose one of supervised, stereo, monocular, endoscopic"),
        ("model.decoder_args.bogus=1", "'model.decoder_args.bogus', which is not an argument of decoder 'unet' "
                                       "(fields: channels, head_sigmoid_start, num_output_channels, upsample_mode, use_skips)"),
        ("model.decoder_args.num_scales=3", "'model.decoder_args.num_scales', which is not an argument of decoder"),
        ("model.encoder_args={output_strid: 16}", "'model.encoder_args.output_strid', which is not an argument of "
                                                  "encoder 'resnet18' (fields: num_input_images, output_stride)"),
        ("model.encoder_args.output_stride=x", "'model.encoder_args.output_stride' must be an integer"),
        ("data.layout_args={velodyne: camera_z}", "'data.layout_args.velodyne', which is not an argument of the "
                                                  "kitti_raw layout (fields: pixel_convention, velodyne_depth"),
        ("optim.step_size=0", "'optim.step_size' must be at least 1 or none"),
        ("model.decoder_args=3", "'model.decoder_args' must be a mapping, got 3"),
        ("objective=3", "override 'objective=3': config field 'objective' must be a mapping, got 3"),
    ],
)
def test_bad_values_are_one_sentence_naming_the_field(override, words):
    with pytest.raises(ConfigError) as err:
        load_config("configs/monodepth2_driving.yaml", [override])
    assert words in str(err.value)
    assert "\n" not in str(err.value)


def test_errors_name_the_file_that_set_the_key(tmp_path):
    (tmp_path / "base.yaml").write_text("objective:\n  name: monocular\n  lambdas: [0.1, 0.01, 0.001]\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\ntrain:\n  epochs: 3\n")
    with pytest.raises(ConfigError) as err:
        load_config(tmp_path / "child.yaml")
    assert str(err.value) == (
        f"{tmp_path / 'base.yaml'}: unknown config key 'objective.lambdas', which is not a field of the "
        f"monocular objective {ALL_FIELDS}."
    )
    (tmp_path / "base.yaml").write_text("model:\n  encoder: godard_resnet50\n")
    (tmp_path / "child.yaml").write_text(
        "base: base.yaml\nmodel:\n  encoder_args: {aspp_after: block1, aspp_args: {rate: [1, 6]}}\n"
    )
    with pytest.raises(ConfigError) as err:
        load_config(tmp_path / "child.yaml")
    assert str(err.value).startswith(f"{tmp_path / 'child.yaml'}: unknown config key 'model.encoder_args.aspp_args.rate'")
    assert "(fields: activation, image_pooling, out_channels, rates, use_bn)" in str(err.value)


def test_yaml_base_and_round_trip(tmp_path):
    (tmp_path / "base.yaml").write_text("train:\n  epochs: 3\noptim:\n  lr: 1e-3\n")
    (tmp_path / "child.yaml").write_text("base: base.yaml\ntrain:\n  batch_size: 2\n")
    cfg = load_config(tmp_path / "child.yaml")
    assert (cfg.train.epochs, cfg.train.batch_size, cfg.optim.lr) == (3, 2, 1e-3)
    save_config(cfg, tmp_path / "resolved.yaml")
    assert load_config(tmp_path / "resolved.yaml") == cfg
    endo = load_config(CONFIGS / "endo_full.yaml")
    save_config(endo, tmp_path / "endo.yaml")
    assert load_config(tmp_path / "endo.yaml") == endo and endo.optim.step_size is None


def test_missing_or_unreadable_file_named(tmp_path):
    with pytest.raises(ConfigError, match="config file 'does-not-exist.yaml' does not exist"):
        load_config("does-not-exist.yaml")
    (tmp_path / "bad.yaml").write_text("a: [\n")
    with pytest.raises(ConfigError, match=f"config file '{tmp_path / 'bad.yaml'}' is not valid YAML") as err:
        load_config(tmp_path / "bad.yaml")
    assert "\n" not in str(err.value)
    (tmp_path / "list.yaml").write_text("- 1\n")
    with pytest.raises(ConfigError, match="must hold a mapping at the top level"):
        load_config(tmp_path / "list.yaml")


# --------------------------------------------------------------------------- the shipped configs


def test_baseline_and_quickstart_are_the_recurrent_papers_baseline():
    # "Training framework" of the recurrent-attention paper: batch 24, Adam 1e-4 with 0.96
    # exponential decay, L1 + 0.001 smoothness, 192x640, depth 1 / (aσ + b) in 0.1-100 m
    cfg = load_config(CONFIGS / "baseline_resnet18.yaml")
    assert cfg.objective == SupervisedObjectiveConfig("supervised", "l1", 1e-3)
    assert (cfg.data.height, cfg.data.width, cfg.train.batch_size, cfg.train.epochs) == (192, 640, 24, 20)
    assert (cfg.model.encoder, cfg.model.bottleneck, cfg.model.decoder) == ("resnet18", "identity", "unet")
    assert (cfg.model.min_depth, cfg.model.max_depth) == (0.1, 100.0)
    assert _lr(cfg) == pytest.approx([1e-4 * 0.96**e for e in range(20)])
    assert (cfg.eval.max_depth, cfg.eval.crop) == (80.0, "garg")
    quick = load_config(CONFIGS / "quickstart.yaml")
    assert quick.objective == cfg.objective and quick.model == cfg.model
    assert (quick.data.height, quick.data.width, quick.optim.lr, quick.train.epochs) == (96, 320, 5e-4, 12)


def test_monodepth2_driving_is_monodepth2():
    # monodepth2 options.py: frame_ids [0, -1, 1], min/max depth 0.1 / 100, disparity_smoothness 1e-3,
    # batch 12, lr 1e-4, 20 epochs, scheduler_step_size 15 (StepLR x0.1 in trainer.py); evaluate_depth.py:
    # median scaling, 80 m cap, Garg crop
    cfg = load_config(CONFIGS / "monodepth2_driving.yaml")
    assert cfg.objective == MonocularObjectiveConfig("monocular", 0.85, 1e-3, True, "resnet18", "none")
    assert cfg.data.frame_offsets == [0, -1, 1]
    assert (cfg.model.min_depth, cfg.model.max_depth, cfg.model.num_scales) == (0.1, 100.0, 4)
    assert (cfg.train.batch_size, cfg.train.epochs, cfg.optim.betas) == (12, 20, [0.9, 0.999])
    assert _lr(cfg) == pytest.approx([1e-4] * 15 + [1e-5] * 5)
    assert (cfg.eval.median_scaling, cfg.eval.max_depth, cfg.eval.crop) == (True, 80.0, "garg")


def test_endo_full_is_the_endoscopic_papers_full_model():
    # the endoscopic paper's "Training" paragraph: Adam (0.9, 0.99), batch 4, α 0.85, λ (0.1, 0.01, 0.001),
    # n = 5 decoder levels with k_i = 0.2, 320x256, 20 epochs, lr 1e-4 scaled by 0.1 after 10 epochs;
    # AF-SfMLearner options.py: position_smoothness 1e-3, max_depth 150, frame_ids [0, -1, 1]
    cfg = load_config(CONFIGS / "endo_full.yaml")
    assert cfg.objective == EndoscopicObjectiveConfig(
        "endoscopic", 0.85, "endo_resnet18", "none", True, True, [0.1, 0.01, 0.001], [0.2] * 5, 1e-3
    )
    assert (cfg.model.encoder, cfg.model.encoder_args, cfg.model.decoder, cfg.model.num_scales) == (
        "endo_resnet18", {"attention": True}, "endo", 5)
    assert (cfg.data.height, cfg.data.width, cfg.data.frame_offsets) == (256, 320, [0, -1, 1])
    assert (cfg.optim.betas, cfg.train.batch_size, cfg.train.epochs) == ([0.9, 0.99], 4, 20)
    assert _lr(cfg) == pytest.approx([1e-4] * 10 + [1e-5] * 10)
    assert (cfg.model.max_depth, cfg.eval.max_depth, cfg.eval.crop, cfg.eval.median_scaling) == (
        150.0, 150.0, "none", True)


def test_step_size_none_keeps_the_old_fake_schedule():
    for name in ("endo_full.yaml", "monodepth2_driving.yaml"):
        cfg = load_config(CONFIGS / name)
        fake = load_config(CONFIGS / name, ["optim.step_size=1000"])
        assert cfg.optim.step_size is None and _lr(cfg) == _lr(fake)


@pytest.mark.parametrize(
    "row, attention, levels",
    [("endo_id1", False, [1.0]), ("endo_id2", True, [1.0]), ("endo_id3", False, [0.2] * 5),
     ("endo_id4", True, [0.2] * 5)],
)
def test_endo_ablation_rows_change_only_their_table_5_switches(row, attention, levels):
    full, cfg = load_config(CONFIGS / "endo_full.yaml"), load_config(CONFIGS / f"{row}.yaml")
    assert cfg.model.encoder_args == {"attention": attention} and cfg.objective.level_weights == levels
    assert cfg.model.num_scales == len(levels)
    assert dataclasses.replace(cfg.objective, level_weights=[0.2] * 5) == full.objective
    assert dataclasses.replace(cfg.model, encoder_args={"attention": True}, num_scales=5) == full.model
    assert dataclasses.replace(cfg.train, out_dir=full.train.out_dir) == full.train
    assert (cfg.data, cfg.optim, cfg.eval) == (full.data, full.optim, full.eval)


def test_cpu_recipes_keep_the_papers_losses():
    endo = load_config(CONFIGS / "endo_recipe_cpu.yaml")
    assert endo.objective == load_config(CONFIGS / "endo_full.yaml").objective
    # the paper's / AF-SfMLearner's 1e-4: at 1e-3 the disparity saturates at its bound (docs/endoscopy.md)
    assert (endo.optim.schedule, endo.optim.lr, endo.data.height, endo.data.width) == ("constant", 1e-4, 64, 96)
    stereo = load_config(CONFIGS / "stereo_recipe_small.yaml")
    assert stereo.objective == StereoObjectiveConfig("stereo", 0.85, 1.0, 0.1, 1.0, 0.3)
    assert stereo.model.decoder_args["num_output_channels"] == 2 and stereo.data.stereo


def test_stereo_rows_are_the_stereo_papers_setup():
    # the stereo paper's section 4: Adam (0.9, 0.999, 1e-8), batch 16 at lr 2e-4, 50 epochs, constant
    # for 30 then halved every 10, 512x256, gamma [0.8, 1.2], brightness [0.5, 2.0], colour [0.8, 1.2];
    # loss weights from monodepth (monodepth_main.py defaults)
    rows = sorted((CONFIGS / "stereo").glob("*.yaml"))
    assert len(rows) >= 30
    for path in rows:
        cfg = load_config(path)
        assert cfg.objective == StereoObjectiveConfig("stereo", 0.85, 1.0, 0.1, 1.0, 0.3), path
        assert (cfg.optim.betas, cfg.optim.eps, cfg.train.batch_size, cfg.train.epochs) == (
            [0.9, 0.999], 1e-8, 16, 50), path
        assert _lr(cfg) == pytest.approx([2e-4] * 30 + [1e-4] * 10 + [5e-5] * 10), path
        a = cfg.data.augment
        assert (a.gamma, a.brightness_scale, a.color_shift, a.flip_prob) == ([0.8, 1.2], [0.5, 2.0], [0.8, 1.2], 0.5)
        assert (cfg.data.height, cfg.data.width, cfg.data.stereo) == (256, 512, True), path
        assert cfg.model.decoder_args["num_output_channels"] == 2, path
    aspp = load_config(CONFIGS / "stereo" / "d2_os16_aspp_1-2-3-4.yaml").model
    assert (aspp.encoder_args, aspp.bottleneck) == ({"output_stride": 16}, "aspp")
    assert aspp.bottleneck_args == {"rates": [1, 2, 3, 4], "out_channels": 256, "image_pooling": True}
    block1 = load_config(CONFIGS / "stereo" / "d4_block1_aspp_1-6-12-18.yaml").model.encoder_args
    assert block1 == {"output_stride": 32, "aspp_after": "block1", "aspp_args": {"rates": [1, 6, 12, 18]}}


def test_recurrent_rows_are_the_recurrent_papers_setup():
    # "Training framework": 10-frame clips, batch 6, the baseline's loss and schedule; learnable h0 (stage 1)
    for path in sorted((CONFIGS / "recurrent").glob("[!_]*.yaml")):
        cfg = load_config(path)
        assert cfg.objective == SupervisedObjectiveConfig("supervised", "l1", 1e-3), path
        assert _lr(cfg) == pytest.approx([1e-4 * 0.96**e for e in range(20)]), path
        if path.stem != "baseline":
            assert (cfg.data.sequence_length, cfg.train.batch_size, cfg.model.bottleneck) == (10, 6, "recurrent")
            assert cfg.model.bottleneck_args["learnable_h0"] is True
    mod3 = load_config(CONFIGS / "recurrent" / "convgru_weights_mod3.yaml").model.bottleneck_args
    assert (mod3["cell"], mod3["modification"], mod3["num_layers"], mod3["attention_k"]) == (
        "convgru", "attention", 2, 3)


# --------------------------------------------------------------------------- checkpoints of older versions


def _flat_objective(**values) -> dict:
    """An objective dict as checkpoints saved it before the typed objectives (every field, old defaults)."""
    old = {"name": "supervised", "depth_loss": "l1", "smoothness_weight": 1e-3, "ssim_weight": 0.85,
           "lr_consistency_weight": 1.0, "appearance_weight": 1.0, "disparity_scale": 0.3, "automasking": True,
           "pose_encoder": "resnet18", "pose_pretrained": "none", "appearance": True, "correspondence": True,
           "lambdas": [0.1, 0.01, 0.001], "level_weights": [], "position_smoothness": 1e-3}
    assert set(old) == LEGACY_OBJECTIVE_FIELDS
    return {**old, **values}


def test_old_flat_objective_dicts_still_load(tmp_path):
    old = to_dict(load_config(CONFIGS / "endo_full.yaml"))
    old["objective"] = _flat_objective(name="endoscopic", pose_encoder="endo_resnet18", level_weights=[0.2] * 5)
    old["optim"]["step_size"] = 1000
    cfg = from_dict(old)
    assert cfg.objective == load_config(CONFIGS / "endo_full.yaml").objective
    flat_stereo = {"objective": _flat_objective(name="stereo", smoothness_weight=0.1, disparity_scale=0.25)}
    assert from_dict(flat_stereo).objective == StereoObjectiveConfig("stereo", 0.85, 1.0, 0.1, 1.0, 0.25)
    assert from_dict({"objective": _flat_objective(depth_loss="berhu")}).objective.depth_loss == "berhu"
    # a resolved config.yaml of such a run loads as it is; a partial flat objective in a file does not
    (tmp_path / "old.yaml").write_text(yaml.safe_dump(old))
    assert load_config(tmp_path / "old.yaml").objective == cfg.objective
    (tmp_path / "partial.yaml").write_text("objective: {name: endoscopic, depth_loss: l1}\n")
    with pytest.raises(ConfigError, match="'objective.depth_loss', which is not a field of the endoscopic"):
        load_config(tmp_path / "partial.yaml")
    with pytest.raises(ConfigError, match="'objective.typo', which is not a field of the stereo objective"):
        from_dict({"objective": {"name": "stereo", "typo": 1}})


# --------------------------------------------------------------------------- parts


def _signature_args(builder, injected: set[str]) -> dict:
    params = inspect.signature(builder).parameters
    out = {n: p.default for n, p in params.items() if n not in injected and p.kind is p.POSITIONAL_OR_KEYWORD}
    return {n: list(d) if isinstance(d, tuple) else d for n, d in out.items()}


def _dataclass_args(cls) -> dict:
    return {f.name: f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
            for f in dataclasses.fields(cls)}


def test_part_argument_dataclasses_are_the_builders_signatures():
    from depthstream.data.formats import (
        FORMATS,
        CityscapesLayout,
        KittiRawLayout,
        KittiStereo2015Layout,
        ScaredLayout,
        VideoLayout,
    )
    from depthstream.models.bottlenecks.recurrent import RecurrentBottleneck
    from depthstream.models.registry import BOTTLENECKS, DECODERS, ENCODERS, import_builtin_parts

    import_builtin_parts()
    tables = {"encoder": ENCODERS, "bottleneck": BOTTLENECKS, "decoder": DECODERS}
    injected = {"pretrained", "in_channels", "num_scales", "self"}
    for kind, table in tables.items():
        assert set(table) == set(PART_ARGS[kind]), kind
        for name, builder in table.items():
            target = RecurrentBottleneck.__init__ if name == "recurrent" else builder
            assert _signature_args(target, injected) == _dataclass_args(PART_ARGS[kind][name]), (kind, name)
    readers = {"kitti_raw": KittiRawLayout, "kitti_stereo2015": KittiStereo2015Layout, "scared": ScaredLayout,
               "cityscapes": CityscapesLayout, "video": VideoLayout}
    assert set(readers) == set(FORMATS) == set(PART_ARGS["layout"])
    for name, cls in readers.items():
        expected = _signature_args(cls, {"root", "depth_source", "split_dir"})
        assert expected == _dataclass_args(PART_ARGS["layout"][name]), name


def test_build_part_keeps_constructor_errors_and_names_bad_argument_sets(monkeypatch):
    from depthstream.config import ModelConfig
    from depthstream.models.depth_net import build_depth_net
    from depthstream.models.registry import DECODERS, import_builtin_parts

    import_builtin_parts()

    def buggy(in_channels, num_scales=4, width=8):
        raise TypeError("unsupported operand type(s) for +: 'int' and 'str'")

    monkeypatch.setitem(DECODERS, "buggy", buggy)
    with pytest.raises(TypeError, match="unsupported operand"):  # a bug inside the constructor is not a config error
        build_depth_net(ModelConfig(decoder="buggy", decoder_args={"width": 4}))
    with pytest.raises(ConfigError, match="config field 'model.decoder_args' does not fit decoder 'buggy'.*depth"):
        build_depth_net(ModelConfig(decoder="buggy", decoder_args={"depth": 4}))  # no dataclass: the signature decides
    with pytest.raises(ConfigError, match="'model.decoder_args.in_channels' is set by depthstream itself"):
        build_depth_net(ModelConfig(decoder="buggy", decoder_args={"in_channels": [1]}))
    with pytest.raises(ConfigError, match="'model.encoder_args.output_strid', which is not an argument of encoder"):
        build_depth_net(ModelConfig(encoder_args={"output_strid": 16}))
