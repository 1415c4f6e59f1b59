"""``vantage train detector|nav``: one command, a subcommand per model kind."""

from __future__ import annotations

import argparse


def setup_train(parser: argparse.ArgumentParser):
    from perception.training import train_detector, train_nav, train_refiner

    sub = parser.add_subparsers(dest="what", metavar="WHAT", required=True)
    for name, module, text in (
        ("detector", train_detector, "train ssd-vgg on a COCO dataset (vantage data "
                                     "detection); the defaults are the shipped first stage's "
                                     "recipe"),
        ("refiner", train_refiner, "train ssd-vgg's second stage (perception.detectors.refine) "
                                   "on its "
                                   "own detections of the training worlds"),
        ("nav", train_nav, "train the navigation network or the classification baseline "
                           "on a confidence manifold"),
    ):
        p = sub.add_parser(name, help=text, description=text)
        p.set_defaults(_run=module.setup(p))
    return lambda args: args._run(args)
