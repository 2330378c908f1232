// The look of every trajopt report: one template function (Typst's "Making a template"
// pattern). It sets the page, the fonts, the numbering of sections, figures and tables, the
// running header, and the title page with the contents. It knows nothing of what a report says:
// main.typ passes the front matter in and the sections come as the body.

#let accent = rgb("#1f4e79")

// The title page: title, subtitle, a table of facts (configuration, versions), the status of
// every section, then the contents.
#let title-page(title, subtitle, facts, statuses) = {
  set par(justify: false)
  v(0.6cm)
  text(22pt, weight: "bold", fill: accent, title)
  v(0.1cm)
  text(11pt, subtitle)
  v(0.3cm)
  set text(8.5pt)
  grid(
    columns: (1.35fr, 1fr),
    column-gutter: 0.5cm,
    {
      text(10pt, weight: "bold")[Configuration and provenance]
      table(
        columns: (auto, 1fr),
        stroke: none,
        inset: (x: 3pt, y: 1.8pt),
        ..facts.map(f => (text(fill: luma(35%), f.at(0)), f.at(1))).flatten(),
      )
    },
    {
      text(10pt, weight: "bold")[Sections]
      table(
        columns: (1fr, auto, auto),
        stroke: none,
        inset: (x: 3pt, y: 1.8pt),
        table.header(..([section], [status], [time]).map(strong)),
        ..statuses
          .map(s => (
            s.title,
            if s.status == "FAILED" { text(fill: red, weight: "bold", s.status) } else { s.status },
            s.seconds,
          ))
          .flatten(),
      )
    },
  )
  v(0.3cm)
  text(12pt, weight: "bold", fill: accent)[Contents]
  outline(title: none, depth: 2, indent: auto)
}

#let report(
  title: "",
  subtitle: "",
  author: "",
  keywords: (),
  facts: (),
  statuses: (),
  body,
) = {
  set document(title: title, author: author, keywords: keywords)
  set text(font: "Libertinus Serif", size: 10pt, lang: "en")
  set par(justify: true, leading: 0.58em, spacing: 0.9em)
  set page(
    paper: "a4",
    margin: (x: 2cm, top: 2.3cm, bottom: 2cm),
    header: context {
      if counter(page).get().first() > 1 {
        // the section that starts on this page, else the last one started before it
        let numbered = query(heading.where(level: 1)).filter(h => h.numbering != none)
        let page = here().page()
        let here-now = numbered.filter(h => h.location().page() == page)
        let before = numbered.filter(h => h.location().page() < page)
        let current = if here-now.len() > 0 { here-now.first() } else if before.len() > 0 {
          before.last()
        }
        set text(8pt, fill: luma(40%))
        title
        h(1fr)
        if current != none {
          let h = current
          numbering(h.numbering, ..counter(heading).at(h.location()))
          [ ]
          h.body
        }
        v(-0.25em)
        line(length: 100%, stroke: 0.4pt + luma(70%))
      }
    },
    footer: context align(center, text(8pt, fill: luma(40%))[
      #author · page #counter(page).display("1 of 1", both: true)
    ]),
  )
  set heading(numbering: "1.1.")
  show heading: set text(fill: accent)
  show heading.where(level: 1): it => {
    pagebreak(weak: true)
    v(0.2cm)
    text(15pt, it)
    v(0.15cm)
  }
  show heading.where(level: 2): set text(11.5pt)
  show figure.where(kind: table): set figure.caption(position: top)
  show figure.where(kind: table): set block(breakable: true)
  show figure.caption: set text(9pt)
  show figure.caption: set par(justify: false)
  show raw: set text(font: "DejaVu Sans Mono", size: 0.85em)

  title-page(title, subtitle, facts, statuses)
  body
}
